//! Generated REAL275-like result frames, for benchmarks and tests of the evaluators (`dualpose
//! bench metrics`, the Python package's timing and its tests).

use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::rotation::{rot_x, rot_y};
use dualpose_geometry::similarity::Similarity;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::results::{FrameResult, GtObject, PredictedObject};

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
