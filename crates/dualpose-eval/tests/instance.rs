//! ADD, ADD-S, the k-d tree, the YCB-Video AUC and LineMOD's strict threshold.

use dualpose_eval::KdTree;
use dualpose_eval::instance::{
    RigidPose, accuracy_below, add, add_s, adds_auc, linemod_distance, linemod_passes,
};
use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_geometry::rotation::{rot_x, rot_y};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn ring(n: usize) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|i| {
            let a = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
            Vector3::new(0.05 * a.cos(), 0.02, 0.05 * a.sin())
        })
        .collect()
}

#[test]
fn identical_poses_give_zero_and_symmetric_objects_need_add_s() {
    let model = ring(360);
    let p = RigidPose {
        rotation: rot_x(0.3),
        translation: Vector3::new(0.1, 0.0, 0.7),
    };
    assert_eq!(add(&model, &p, &p), 0.0);
    assert_eq!(add_s(&model, &p, &p), 0.0);
    // Rotating a ring about its own axis by a multiple of its point spacing: ADD > 0, ADD-S = 0.
    let spun = RigidPose {
        rotation: p.rotation * rot_y(2.0 * std::f64::consts::PI * 40.0 / 360.0),
        translation: p.translation,
    };
    assert!(add(&model, &p, &spun) > 0.02);
    assert!(add_s(&model, &p, &spun) < 1e-9);
    // LineMOD uses ADD-S only for eggbox (10) and glue (11).
    assert!(linemod_distance(10, &model, &p, &spun) < 1e-9);
    assert!(linemod_distance(1, &model, &p, &spun) > 0.02);
    let shifted = RigidPose {
        rotation: Matrix3::identity(),
        translation: Vector3::new(0.01, 0.0, 0.0),
    };
    let origin = RigidPose {
        rotation: Matrix3::identity(),
        translation: Vector3::zeros(),
    };
    assert!((add(&model, &origin, &shifted) - 0.01).abs() < 1e-12);
}

#[test]
fn kd_tree_matches_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let points: Vec<[f64; 3]> = (0..2000)
        .map(|_| [rng.random(), rng.random(), rng.random()])
        .collect();
    let tree = KdTree::new(points.clone());
    for _ in 0..300 {
        let q = [
            rng.random_range(-0.2..1.2),
            rng.random_range(-0.2..1.2),
            rng.random_range(-0.2..1.2),
        ];
        let brute = points
            .iter()
            .map(|p| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        assert_eq!(tree.nearest_distance(&q), brute);
    }
    assert_eq!(
        KdTree::new(Vec::new()).nearest_distance(&[0.0; 3]),
        f64::INFINITY
    );
}

#[test]
fn vocap_auc_on_a_hand_made_list() {
    // Sorted: 0.02, 0.05, 0.08, then 0.15 (> 0.1) and inf count as failures; n = 5.
    // Accuracy steps: 0.2 from 0.02, 0.4 from 0.05, 0.6 from 0.08 to 0.1.
    // Area = (0.05 - 0.02) * 0.4 + (0.08 - 0.05) * 0.6 + (0.1 - 0.08) * 0.6 + 0.02 * 0.2, over 0.1.
    let d = [0.08, f64::INFINITY, 0.02, 0.15, 0.05];
    let expected = (0.02 * 0.2 + 0.03 * 0.4 + 0.03 * 0.6 + 0.02 * 0.6) / 0.1;
    assert!(
        (adds_auc(&d, 0.1) - expected).abs() < 1e-12,
        "{} vs {expected}",
        adds_auc(&d, 0.1)
    );
    assert_eq!(adds_auc(&[f64::INFINITY, 0.5], 0.1), 0.0);
    assert_eq!(adds_auc(&[], 0.1), 0.0);
    assert!((adds_auc(&[0.0, 0.0], 0.1) - 1.0).abs() < 1e-12);
    // Ties: the first element of a tie group supplies the accuracy of the step that ends there
    // (1/3 on [0, 0.05]); the last accuracy (2/3) holds from 0.05 to 0.1.
    let tied = adds_auc(&[0.05, 0.05, 0.2], 0.1);
    assert!(
        (tied - (0.05 / 3.0 + 0.05 * 2.0 / 3.0) / 0.1).abs() < 1e-12,
        "{tied}"
    );
    assert!((accuracy_below(&d, 0.02) - 0.0).abs() < 1e-12);
    assert!((accuracy_below(&d, 0.021) - 0.2).abs() < 1e-12);
}

#[test]
fn linemod_threshold_is_strict() {
    let diameter = 0.137;
    assert!(
        !linemod_passes(0.1 * diameter, diameter),
        "exactly 10 % of the diameter fails"
    );
    assert!(linemod_passes(0.1 * diameter * (1.0 - 1e-12), diameter));
}
