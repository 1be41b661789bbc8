//! What a generated dataset is, for `dualpose synth` (its arguments, with the `clap` feature)
//! and a configuration's `[data.synthesize]` alike: the layouts ([`SynthStyle`]) and the
//! settings ([`SynthSettings`]), with one default each. The generator itself is
//! `dualpose-synth`; the training library reads these settings without depending on it.

use std::path::PathBuf;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use dualpose_geometry::datasets::Dataset;

use crate::nocs::Style;

/// Every layout `dualpose synth` writes: the NOCS styles and the instance-level ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SynthStyle {
    /// NOCS CAMERA or REAL.
    Nocs(Style),
    /// An instance-level dataset's layout: YCB-Video or LineMOD (never
    /// [`Dataset::Nocs`], which the parser refuses).
    Instance(Dataset),
}

impl std::str::FromStr for SynthStyle {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ycb" => Ok(Self::Instance(Dataset::Ycb)),
            "linemod" => Ok(Self::Instance(Dataset::Linemod)),
            other => other.parse().map(Self::Nocs).map_err(|_| {
                format!("unknown style `{other}` (expected camera, real, ycb or linemod)")
            }),
        }
    }
}

impl std::fmt::Display for SynthStyle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Nocs(style) => write!(f, "{style}"),
            Self::Instance(dataset) => f.write_str(dataset.name()),
        }
    }
}

impl SynthStyle {
    /// The dataset whose layout it writes.
    pub fn dataset(self) -> Dataset {
        match self {
            Self::Nocs(_) => Dataset::Nocs,
            Self::Instance(dataset) => dataset,
        }
    }

    /// The NOCS style of the generator's settings (instance-level layouts keep CAMERA's
    /// defaults, which they do not read).
    pub fn nocs(self) -> Style {
        match self {
            Self::Nocs(style) => style,
            Self::Instance(_) => Style::Camera,
        }
    }
}

/// What to generate and where.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct SynthSettings {
    /// Output folder (created; must be empty or missing). In a configuration: `root`, by
    /// default `data.root`.
    #[cfg_attr(feature = "clap", arg(long = "out", value_name = "DIR"))]
    pub root: PathBuf,
    /// Layout: `camera` (CAMERA25-like) or `real` (REAL275-like) category-level data, or `ycb`
    /// (YCB-Video) or `linemod` (DenseFusion's LineMOD) instance-level data.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = SynthSettings::default().style))]
    pub style: SynthStyle,
    /// Number of images over all splits.
    #[cfg_attr(feature = "clap", arg(long))]
    pub images: usize,
    /// Seed of every random choice; the same seed gives the same files.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = SynthSettings::default().seed))]
    pub seed: u64,
    /// Seed of the objects alone (their shapes, colours and textures, and the distractor
    /// meshes), when it differs from `seed`, which then draws only the scenes, views and noise:
    /// another scene seed shows the same objects in new scenes, another objects seed the same
    /// kind of scenes with other objects (reshaped and recoloured).
    #[cfg_attr(feature = "clap", arg(long, value_name = "N"))]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub objects_seed: Option<u64>,
    /// Seed of the instance-level objects' colours alone, when it differs from the objects
    /// seed: the same shapes (and scenes) recoloured (YCB and LineMOD styles; a NOCS style's
    /// colours are drawn per scene and refuse it).
    #[cfg_attr(feature = "clap", arg(long, value_name = "N"))]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub colours_seed: Option<u64>,
    /// Camera views per scene (YCB: frames per video; LineMOD frames are all distinct scenes).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = SynthSettings::default().views_per_scene))]
    pub views_per_scene: usize,
    /// Training shape instances per class.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = SynthSettings::default().train_models))]
    pub train_models: usize,
    /// Unseen shape instances per class (test split only).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = SynthSettings::default().test_models))]
    pub test_models: usize,
    /// Fraction of scenes in the test split (LineMOD: of each object's frames).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = SynthSettings::default().test_fraction))]
    pub test_fraction: f64,
    /// Fraction of scenes in the holdout (validation) split.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = SynthSettings::default().holdout_fraction))]
    pub holdout_fraction: f64,
    /// Depth noise at 1 m in millimetres (grows with depth squared).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = SynthSettings::default().depth_noise_mm))]
    pub depth_noise_mm: f64,
    /// Fraction of depth pixels dropped (and half of the depth-edge pixels).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = SynthSettings::default().depth_holes))]
    pub depth_holes: f64,
    /// Perturb the segmentation results (jittered masks, missed and false detections).
    #[cfg_attr(feature = "clap", arg(long))]
    pub detection_noise: bool,
    /// Worker threads (default: all cores; in a configuration, `data.workers`).
    #[cfg_attr(feature = "clap", arg(long))]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub threads: Option<usize>,
}

impl Default for SynthSettings {
    /// No images yet; 10 views per scene, 6 training and 2 test shape instances per class, 20 %
    /// test and 10 % holdout scenes, exact depth, ground-truth detections, all cores.
    fn default() -> Self {
        Self {
            root: PathBuf::new(),
            style: SynthStyle::Nocs(Style::Camera),
            images: 0,
            seed: 0,
            objects_seed: None,
            colours_seed: None,
            views_per_scene: 10,
            train_models: 6,
            test_models: 2,
            test_fraction: 0.2,
            holdout_fraction: 0.1,
            depth_noise_mm: 0.0,
            depth_holes: 0.0,
            detection_noise: false,
            threads: None,
        }
    }
}

impl Serialize for SynthStyle {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for SynthStyle {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn styles_read_and_write_by_name_and_settings_take_every_field() {
        for name in ["camera", "real", "ycb", "linemod"] {
            let style: SynthStyle = name.parse().expect(name);
            assert_eq!(style.to_string(), name);
        }
        assert!("cad".parse::<SynthStyle>().is_err());
        let parsed: SynthSettings = serde_json::from_str(
            r#"{"style": "ycb", "images": 12, "depth_noise_mm": 3.0, "detection_noise": true}"#,
        )
        .expect("settings");
        assert_eq!(parsed.style, SynthStyle::Instance(Dataset::Ycb));
        assert_eq!((parsed.images, parsed.depth_noise_mm), (12, 3.0));
        assert!(parsed.detection_noise && parsed.threads.is_none());
        assert_eq!(
            parsed.views_per_scene,
            SynthSettings::default().views_per_scene
        );
        assert!(serde_json::from_str::<SynthSettings>(r#"{"images": 1, "shadows": 1}"#).is_err());
    }
}
