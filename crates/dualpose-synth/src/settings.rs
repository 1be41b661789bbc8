//! The settings of a generated dataset, one type for `dualpose synth` (its arguments, with the
//! `clap` feature) and for a configuration's `[data.synthesize]`, with one default each.

use std::path::PathBuf;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::{SynthConfig, SynthStyle};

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
    #[cfg_attr(feature = "clap", arg(long, default_value = "camera"))]
    pub style: SynthStyle,
    /// Number of images over all splits.
    #[cfg_attr(feature = "clap", arg(long))]
    pub images: usize,
    /// Seed of every random choice; the same seed gives the same files.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 0))]
    pub seed: u64,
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
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 0.0))]
    pub depth_noise_mm: f64,
    /// Fraction of depth pixels dropped (and half of the depth-edge pixels).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 0.0))]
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
    /// No images yet; otherwise the generator's defaults ([`SynthConfig::new`]).
    fn default() -> Self {
        let base = SynthConfig::new(dualpose_data::nocs::Style::Camera, 0, 0);
        Self {
            root: PathBuf::new(),
            style: SynthStyle::Nocs(base.style),
            images: 0,
            seed: 0,
            views_per_scene: base.views_per_scene,
            train_models: base.train_models,
            test_models: base.test_models,
            test_fraction: base.test_fraction,
            holdout_fraction: base.holdout_fraction,
            depth_noise_mm: base.depth_noise_mm,
            depth_holes: base.depth_holes,
            detection_noise: base.detection_noise,
            threads: None,
        }
    }
}

impl SynthSettings {
    /// The generator's configuration (threads: `threads`, else `default_threads`).
    pub fn config(&self, default_threads: usize) -> SynthConfig {
        let mut config = SynthConfig::new(self.style.nocs(), self.images, self.seed);
        config.views_per_scene = self.views_per_scene;
        config.train_models = self.train_models;
        config.test_models = self.test_models;
        config.test_fraction = self.test_fraction;
        config.holdout_fraction = self.holdout_fraction;
        config.depth_noise_mm = self.depth_noise_mm;
        config.depth_holes = self.depth_holes;
        config.detection_noise = self.detection_noise;
        config.threads = self.threads.unwrap_or(default_threads);
        config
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
    fn the_defaults_are_the_generators_and_a_configuration_names_every_field() {
        let base = SynthConfig::new(dualpose_data::nocs::Style::Camera, 5, 3);
        let settings = SynthSettings {
            images: 5,
            seed: 3,
            ..SynthSettings::default()
        };
        assert_eq!(settings.config(base.threads), base);
        let text = "style = \"ycb\"\nimages = 12\ndepth_noise_mm = 3.0\ndetection_noise = true\n";
        let parsed: SynthSettings = toml_like(text);
        assert_eq!(parsed.style.to_string(), "ycb");
        assert_eq!((parsed.images, parsed.depth_noise_mm), (12, 3.0));
        assert!(parsed.detection_noise && parsed.threads.is_none());
    }

    /// A tiny `key = value` reader for the test (the workspace's TOML parser sits above).
    fn toml_like(text: &str) -> SynthSettings {
        let mut map = serde_json::Map::new();
        for line in text.lines() {
            let (key, value) = line.split_once(" = ").expect("key = value");
            map.insert(key.into(), serde_json::from_str(value).expect("value"));
        }
        serde_json::from_value(serde_json::Value::Object(map)).expect("settings")
    }
}
