//! `dualpose bench metrics`: speed of the NOCS evaluator on generated result frames.

pub use dualpose_eval::generated::generated_frames;
use dualpose_eval::nocs::{EvalOptions, NocsEvaluator};
use dualpose_geometry::iou::IouMode;
use serde::Serialize;

use crate::{Result, bail, median_seconds};

/// What `dualpose bench metrics` measures.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct MetricsSettings {
    /// Number of generated images (REAL275's test split has 2,754).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = MetricsSettings::default().images))]
    pub images: usize,
    /// Timed repetitions (after one warm-up run).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = MetricsSettings::default().iters))]
    pub iters: usize,
}

impl Default for MetricsSettings {
    fn default() -> Self {
        Self {
            images: 2754,
            iters: 3,
        }
    }
}

/// The result (the JSON record of `bench metrics --json`).
#[derive(Debug, Clone, Serialize)]
pub struct MetricsRecord {
    /// Images evaluated.
    pub images: usize,
    /// Ground-truth objects.
    pub gt_objects: usize,
    /// Predictions.
    pub predictions: usize,
    /// The 3D IoU mode.
    pub iou_mode: String,
    /// Median seconds of one full evaluation (all grids, all classes).
    pub seconds: f64,
    /// Images per second.
    pub images_per_second: f64,
}

/// Measures a full evaluation of generated frames.
pub fn measure(settings: &MetricsSettings) -> Result<MetricsRecord> {
    if settings.images == 0 {
        bail!("--images must be at least 1");
    }
    let frames = generated_frames(settings.images, 7);
    let evaluate = || {
        let mut evaluator = NocsEvaluator::new(EvalOptions {
            iou_mode: IouMode::Legacy,
            ..EvalOptions::default()
        });
        for frame in &frames {
            evaluator.add(frame);
        }
        std::hint::black_box(evaluator.finish());
        Ok(())
    };
    let seconds = median_seconds(settings.iters, evaluate)?;
    Ok(MetricsRecord {
        images: frames.len(),
        gt_objects: frames.iter().map(|f| f.gt.len()).sum(),
        predictions: frames.iter().map(|f| f.predictions.len()).sum(),
        iou_mode: IouMode::Legacy.to_string(),
        seconds,
        images_per_second: frames.len() as f64 / seconds,
    })
}

impl MetricsRecord {
    /// The one-line summary.
    pub fn summary(&self) -> String {
        format!(
            "metrics: {} images ({} GT, {} predictions), {:.3} s per full evaluation, {:.0} images/s",
            self.images, self.gt_objects, self.predictions, self.seconds, self.images_per_second
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_frames_are_deterministic_and_evaluable() {
        let a = generated_frames(20, 3);
        assert_eq!(a, generated_frames(20, 3));
        let mut evaluator = NocsEvaluator::new(EvalOptions::default());
        for frame in &a {
            evaluator.add(frame);
        }
        let metrics = evaluator.finish();
        let iou25 = metrics.iou_at(&metrics.mean, 0.25).unwrap_or(f64::NAN);
        assert!(iou25 > 0.5 && iou25 <= 1.0, "{iou25}");
        let record = measure(&MetricsSettings {
            images: 5,
            iters: 1,
        })
        .expect("bench");
        assert_eq!(record.images, 5);
        assert!(record.images_per_second > 0.0);
        let json = serde_json::to_string(&[&record]).unwrap();
        assert!(json.contains("images_per_second"));
        assert!(
            measure(&MetricsSettings {
                images: 0,
                iters: 1,
            })
            .is_err()
        );
    }
}
