//! `dualpose bench metrics`: speed of the NOCS evaluator on generated result frames.

use dualpose_eval::nocs::{EvalOptions, NocsEvaluator};
use dualpose_eval::results::{FrameResult, GtObject, PredictedObject};
use dualpose_geometry::iou::IouMode;
use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::rotation::{rot_x, rot_y};
use dualpose_geometry::similarity::Similarity;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::{Result, bail, median_seconds};

/// What `dualpose bench metrics` measures.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct MetricsSettings {
    /// Number of generated images (REAL275's test split has 2,754).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 2754))]
    pub images: usize,
    /// Timed repetitions (after one warm-up run).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 3))]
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

/// REAL275-like frames: 2 to 6 objects, predictions a few degrees and centimetres off, misses,
/// class confusions and false positives, deterministic from `seed`.
pub fn generated_frames(images: usize, seed: u64) -> Vec<FrameResult> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..images)
        .map(|i| {
            let mut frame = FrameResult {
                image_path: format!("generated/{i:05}"),
                ..FrameResult::default()
            };
            for _ in 0..rng.random_range(2..=6) {
                let class_id = rng.random_range(1..=6);
                let scale = rng.random_range(0.08..0.35);
                let rotation =
                    rot_y(rng.random_range(-3.1..3.1)) * rot_x(rng.random_range(-0.3..0.3));
                let translation = Vector3::new(
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(0.6..1.2),
                );
                let scales = Vector3::new(
                    rng.random_range(0.3..1.0),
                    rng.random_range(0.3..1.0),
                    rng.random_range(0.3..1.0),
                )
                .normalize();
                let gt = Similarity {
                    scale,
                    rotation,
                    translation,
                };
                frame.gt.push(GtObject {
                    class_id,
                    pose: Some(gt.to_matrix()),
                    scales,
                    handle_visible: rng.random_bool(0.7),
                    bbox: [0; 4],
                });
                if rng.random_bool(0.15) {
                    continue;
                }
                let noise = rot_y(rng.random_range(-0.1..0.1)) * rot_x(rng.random_range(-0.1..0.1));
                let offset = Vector3::new(
                    rng.random_range(-0.02..0.02),
                    rng.random_range(-0.02..0.02),
                    rng.random_range(-0.02..0.02),
                );
                let predicted = Similarity {
                    scale: scale * rng.random_range(0.92..1.08),
                    rotation: noise * rotation,
                    translation: translation + offset,
                };
                frame.predictions.push(PredictedObject {
                    class_id: if rng.random_bool(0.05) {
                        rng.random_range(1..=6)
                    } else {
                        class_id
                    },
                    pose: Some(predicted.to_matrix()),
                    scales,
                    score: rng.random_range(0.3..1.0),
                    bbox: [0; 4],
                });
            }
            frame
        })
        .collect()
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
