//! The generator's settings for a NOCS-format dataset ([`SynthConfig`]), made from the
//! user-facing [`SynthSettings`], and their check.

use serde::Serialize;

use dualpose_data::nocs::Style;

use crate::{SynthError, SynthSettings, SynthStyle};

/// Settings of a synthetic dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SynthConfig {
    /// File conventions and intrinsics: CAMERA or REAL.
    #[serde(serialize_with = "display")]
    pub style: Style,
    /// Number of images over all splits.
    pub images: usize,
    /// Seed of every random choice.
    pub seed: u64,
    /// Seed of the objects when it differs from `seed` ([`SynthConfig::objects_seed`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub objects_seed: Option<u64>,
    /// Seed of the instance-level objects' colours when it differs from the objects seed
    /// (the same shapes recoloured).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub colours_seed: Option<u64>,
    /// Camera views per scene (CAMERA folders hold 10).
    pub views_per_scene: usize,
    /// Shape instances per class seen in training.
    pub train_models: usize,
    /// Unseen shape instances per class, used only by the test split.
    pub test_models: usize,
    /// Fraction of scenes in the test split.
    pub test_fraction: f64,
    /// Fraction of scenes in the holdout (validation) split.
    pub holdout_fraction: f64,
    /// Objects of the six classes per scene, inclusive range.
    pub objects: (usize, usize),
    /// Distractor objects per scene, inclusive range.
    pub distractors: (usize, usize),
    /// Depth noise standard deviation at 1 m, millimetres (grows with depth squared); 0 = exact.
    pub depth_noise_mm: f64,
    /// Fraction of depth pixels dropped at random, plus half of the pixels at depth edges.
    pub depth_holes: f64,
    /// Perturb the segmentation results: jittered masks, dropped and false detections, scores.
    pub detection_noise: bool,
    /// Worker threads.
    pub threads: usize,
}

fn display<S: serde::Serializer, T: std::fmt::Display>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&v.to_string())
}

impl SynthConfig {
    /// Defaults for a style: 3 to 6 objects and up to 2 distractors per scene, 10 views per
    /// scene, 6 training and 2 test instances per class, 20 % test and 10 % holdout scenes, exact
    /// depth, ground-truth detections.
    pub fn new(style: Style, images: usize, seed: u64) -> Self {
        let settings = SynthSettings {
            style: SynthStyle::Nocs(style),
            images,
            seed,
            ..SynthSettings::default()
        };
        Self::from_settings(
            &settings,
            std::thread::available_parallelism().map_or(1, |n| n.get()),
        )
    }

    /// The generator's configuration of `settings` (one default each, [`SynthSettings`]'s;
    /// threads: `settings.threads`, else `default_threads`).
    pub fn from_settings(settings: &SynthSettings, default_threads: usize) -> Self {
        Self {
            style: settings.style.nocs(),
            images: settings.images,
            seed: settings.seed,
            objects_seed: settings.objects_seed,
            colours_seed: settings.colours_seed,
            views_per_scene: settings.views_per_scene,
            train_models: settings.train_models,
            test_models: settings.test_models,
            test_fraction: settings.test_fraction,
            holdout_fraction: settings.holdout_fraction,
            objects: (3, 6),
            distractors: (0, 2),
            depth_noise_mm: settings.depth_noise_mm,
            depth_holes: settings.depth_holes,
            detection_noise: settings.detection_noise,
            threads: settings.threads.unwrap_or(default_threads),
        }
    }

    /// The seed the objects are drawn from: `objects_seed`, else `seed`.
    pub fn objects_seed(&self) -> u64 {
        self.objects_seed.unwrap_or(self.seed)
    }

    pub(crate) fn check(&self) -> Result<(), SynthError> {
        let fail = |m: String| Err(SynthError::Config(m));
        if self.images == 0 {
            return fail("images must be at least 1".into());
        }
        if self.views_per_scene == 0 || self.views_per_scene > 10_000 {
            return fail(format!(
                "views_per_scene {} is not in 1..=10000",
                self.views_per_scene
            ));
        }
        if self.train_models == 0 || self.test_models == 0 {
            return fail("train_models and test_models must be at least 1".into());
        }
        for (name, f) in [
            ("test_fraction", self.test_fraction),
            ("holdout_fraction", self.holdout_fraction),
        ] {
            if !(0.0..1.0).contains(&f) {
                return fail(format!("{name} {f} is not in [0, 1)"));
            }
        }
        if self.objects.0 == 0 || self.objects.0 > self.objects.1 || self.objects.1 > 20 {
            return fail(format!(
                "objects {:?} must be a range within 1..=20",
                self.objects
            ));
        }
        if self.distractors.0 > self.distractors.1 || self.distractors.1 > 10 {
            return fail(format!(
                "distractors {:?} must be a range within 0..=10",
                self.distractors
            ));
        }
        if !(self.depth_noise_mm >= 0.0 && self.depth_noise_mm.is_finite()) {
            return fail(format!(
                "depth_noise_mm {} must be >= 0",
                self.depth_noise_mm
            ));
        }
        if !(0.0..1.0).contains(&self.depth_holes) {
            return fail(format!("depth_holes {} is not in [0, 1)", self.depth_holes));
        }
        if self.threads == 0 {
            return fail("threads must be at least 1".into());
        }
        Ok(())
    }
}
