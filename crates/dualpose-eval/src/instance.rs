//! Instance-level metrics: ADD, ADD-S, the YCB-Video ADD-S AUC and LineMOD's ADD(S) accuracy.

use dualpose_geometry::nalgebra::{Matrix3, Vector3};

use crate::kdtree::KdTree;

/// A rigid pose `x -> R x + t` (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidPose {
    /// Rotation.
    pub rotation: Matrix3<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
}

impl RigidPose {
    fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }
}

/// ADD: the mean distance between corresponding model points under the two poses
/// (NaN for an empty model).
pub fn add(model: &[Vector3<f64>], gt: &RigidPose, estimate: &RigidPose) -> f64 {
    model
        .iter()
        .map(|p| (gt.apply(p) - estimate.apply(p)).norm())
        .sum::<f64>()
        / model.len() as f64
}

/// ADD-S as the YCB toolbox (`adi`): each GT-posed point to its nearest estimated-posed point,
/// averaged (exact, with a k-d tree).
pub fn add_s(model: &[Vector3<f64>], gt: &RigidPose, estimate: &RigidPose) -> f64 {
    let tree = KdTree::new(model.iter().map(|p| estimate.apply(p).into()).collect());
    model
        .iter()
        .map(|p| tree.nearest_distance(&gt.apply(p).into()))
        .sum::<f64>()
        / model.len() as f64
}

/// The YCB-Video toolbox's area under the accuracy-threshold curve up to `max_distance` (0.1 m),
/// normalised to [0, 1] (`VOCap`). Distances above the maximum (and `inf`, which stands for a
/// missed detection) count as failures. No finite distance gives 0.
pub fn adds_auc(distances: &[f64], max_distance: f64) -> f64 {
    let n = distances.len();
    if n == 0 {
        return 0.0;
    }
    let mut d: Vec<f64> = distances
        .iter()
        .map(|&x| {
            if x > max_distance || x.is_nan() {
                f64::INFINITY
            } else {
                x
            }
        })
        .collect();
    d.sort_by(f64::total_cmp);
    let finite: Vec<(f64, f64)> = d
        .iter()
        .enumerate()
        .filter(|(_, x)| x.is_finite())
        .map(|(k, &x)| (x, (k + 1) as f64 / n as f64))
        .collect();
    let Some(&(_, last_accuracy)) = finite.last() else {
        return 0.0;
    };
    let mut rec = vec![0.0];
    let mut prec = vec![0.0];
    for &(x, a) in &finite {
        rec.push(x);
        prec.push(a);
    }
    rec.push(max_distance);
    prec.push(last_accuracy);
    for i in 1..prec.len() {
        prec[i] = prec[i].max(prec[i - 1]);
    }
    let mut area = 0.0;
    for i in 1..rec.len() {
        if rec[i] != rec[i - 1] {
            area += (rec[i] - rec[i - 1]) * prec[i];
        }
    }
    area / max_distance
}

/// Fraction of distances strictly below `threshold` (the toolbox's "< 2 cm" with 0.02).
pub fn accuracy_below(distances: &[f64], threshold: f64) -> f64 {
    if distances.is_empty() {
        return 0.0;
    }
    distances.iter().filter(|&&d| d < threshold).count() as f64 / distances.len() as f64
}

/// The LineMOD distance of one frame: ADD, or ADD-S for eggbox and glue.
pub fn linemod_distance(
    object_id: u32,
    model: &[Vector3<f64>],
    gt: &RigidPose,
    estimate: &RigidPose,
) -> f64 {
    if dualpose_geometry::datasets::Dataset::Linemod.is_symmetric(object_id) {
        add_s(model, gt, estimate)
    } else {
        add(model, gt, estimate)
    }
}

/// Whether a LineMOD frame passes: distance strictly below 10 % of the diameter (metres).
pub fn linemod_passes(distance: f64, diameter: f64) -> bool {
    distance < 0.1 * diameter
}
