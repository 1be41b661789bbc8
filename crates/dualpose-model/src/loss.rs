//! Training and refinement losses.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::model::PoseOutput;
use crate::rotation::quaternion_to_matrix;

/// Which loss (`optim.loss`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Huber, mean over elements per term: the official code (`tf.losses.huber_loss`).
    #[default]
    Huber,
    /// The paper's Eq. 6-8: unsquared Euclidean norms averaged over the batch (and points).
    L2,
}

/// A loss: its kind and, for Huber, the threshold between its quadratic and linear parts
/// (`optim.loss`, `optim.huber_delta`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Loss {
    /// Huber or L2.
    pub kind: LossKind,
    /// Huber's delta (the official 1 by default); unused by L2.
    pub huber_delta: f64,
}

impl Loss {
    /// The official code's loss: Huber with delta 1.
    pub const OFFICIAL: Self = Self::huber(1.0);

    /// Huber with threshold `delta`.
    pub const fn huber(delta: f64) -> Self {
        Self {
            kind: LossKind::Huber,
            huber_delta: delta,
        }
    }

    /// The paper's L2 norms.
    pub const fn l2() -> Self {
        Self {
            kind: LossKind::L2,
            huber_delta: 1.0,
        }
    }
}

impl Default for Loss {
    fn default() -> Self {
        Self::OFFICIAL
    }
}

impl std::fmt::Display for Loss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.kind {
            LossKind::Huber => write!(f, "huber (delta {})", self.huber_delta),
            LossKind::L2 => f.write_str("l2"),
        }
    }
}

/// Ground-truth targets of a batch.
#[derive(Debug, Clone)]
pub struct PoseTargets {
    /// q* `[B, 4]`: quaternion of R*^T (canonicalised for symmetric classes).
    pub quaternion: Tensor<2>,
    /// t* `[B, 3]`, relative to the centroid.
    pub translation: Tensor<2>,
    /// s* `[B, 3]`, metric extents.
    pub size: Tensor<2>,
}

/// The loss and its terms.
#[derive(Debug, Clone)]
pub struct LossTerms {
    /// `explicit + lambda * implicit`, `[1]`.
    pub total: Tensor<1>,
    /// The explicit term, `[1]`.
    pub explicit: Tensor<1>,
    /// The implicit term (zero without an implicit decoder), `[1]`.
    pub implicit: Tensor<1>,
}

/// The Huber loss of each element of `difference`, as `tf.losses.huber_loss`: `a^2 / 2` for
/// `|a| <= delta`, `delta (|a| - delta / 2)` beyond.
fn huber_elements<const D: usize>(difference: Tensor<D>, delta: f64) -> Tensor<D> {
    let a = difference.abs();
    let quadratic = a.clone().clamp_max(delta);
    let linear = a - quadratic.clone();
    quadratic.powi_scalar(2) * 0.5 + linear * delta
}

/// `sqrt(sum e^2 + 1e-12)` of each row of the last axis of `difference` (the axis kept as 1).
fn row_norms<const D: usize>(difference: Tensor<D>) -> Tensor<D> {
    (difference.powi_scalar(2).sum_dim(D - 1) + 1e-12).sqrt()
}

/// Mean Huber of `prediction - target` over all elements ([`huber_elements`]).
pub fn huber<const D: usize>(prediction: Tensor<D>, target: Tensor<D>, delta: f64) -> Tensor<1> {
    huber_elements(prediction - target, delta).mean()
}

/// Mean over all rows of the last axis of `sqrt(sum e^2 + 1e-12)`.
pub fn mean_norm<const D: usize>(prediction: Tensor<D>, target: Tensor<D>) -> Tensor<1> {
    row_norms(prediction - target).mean()
}

/// One term of `loss` between `prediction` and `target`.
pub fn distance<const D: usize>(loss: Loss, prediction: Tensor<D>, target: Tensor<D>) -> Tensor<1> {
    match loss.kind {
        LossKind::Huber => huber(prediction, target, loss.huber_delta),
        LossKind::L2 => mean_norm(prediction, target),
    }
}

/// Per row of the last axis, the distance of `loss` between `a` and `b` (Huber: the mean of the
/// row's element losses; L2: the row's norm), the last axis kept as 1: the per-row form of
/// [`distance`], whose mean over equal rows it is.
pub fn row_distance<const D: usize>(loss: Loss, a: Tensor<D>, b: Tensor<D>) -> Tensor<D> {
    match loss.kind {
        LossKind::Huber => huber_elements(a - b, loss.huber_delta).mean_dim(D - 1),
        LossKind::L2 => row_norms(a - b),
    }
}

/// `quat2mat(q) (p - t) / (|s| + 1e-10)` for points `[B, N, 3]`: the canonical coordinates a pose
/// implies (the implicit decoder's target for the GT pose, its refinement target for a predicted
/// one).
pub fn canonical_from_pose(
    points: Tensor<3>,
    quaternion: Tensor<2>,
    translation: Tensor<2>,
    size: Tensor<2>,
) -> Tensor<3> {
    let rotation = quaternion_to_matrix(quaternion); // [B, 3, 3]
    let centred = points - translation.unsqueeze_dim::<3>(1); // [B, N, 3]
    let scale = size.powi_scalar(2).sum_dim(1).sqrt() + 1e-10; // [B, 1]
    centred.matmul(rotation.swap_dims(1, 2)) / scale.unsqueeze_dim::<3>(2)
}

/// `L_exp + lambda * L_im` of a batch.
pub fn training_loss(
    output: &PoseOutput,
    targets: &PoseTargets,
    points: Tensor<3>,
    loss: Loss,
    lambda: f64,
) -> LossTerms {
    let terms = term_losses(output, targets, points, loss);
    let explicit = terms.quaternion + terms.translation + terms.size;
    let implicit = terms.implicit.unwrap_or_else(|| explicit.zeros_like());
    LossTerms {
        total: explicit.clone() + implicit.clone() * lambda,
        explicit,
        implicit,
    }
}

/// The terms of [`training_loss`] apart, each `[1]`: the explicit loss is the sum of the first
/// three.
#[derive(Debug, Clone)]
pub struct TermLosses {
    /// The quaternion's.
    pub quaternion: Tensor<1>,
    /// The translation's.
    pub translation: Tensor<1>,
    /// The size's.
    pub size: Tensor<1>,
    /// The implicit decoder's canonical points' (`None` without an implicit decoder).
    pub implicit: Option<Tensor<1>>,
}

/// The terms of [`training_loss`] of a batch, apart.
pub fn term_losses(
    output: &PoseOutput,
    targets: &PoseTargets,
    points: Tensor<3>,
    loss: Loss,
) -> TermLosses {
    let implicit = output.canonical.as_ref().map(|canonical| {
        let target = canonical_from_pose(
            points,
            targets.quaternion.clone(),
            targets.translation.clone(),
            targets.size.clone(),
        );
        distance(loss, canonical.clone(), target)
    });
    TermLosses {
        quaternion: distance(loss, output.quaternion.clone(), targets.quaternion.clone()),
        translation: distance(
            loss,
            output.translation.clone(),
            targets.translation.clone(),
        ),
        size: distance(loss, output.size.clone(), targets.size.clone()),
        implicit,
    }
}

/// The refinement loss: the disagreement between the implicit decoder's canonical points and
/// those implied by the explicit pose. `None` without an implicit decoder.
pub fn consistency_loss(output: &PoseOutput, points: Tensor<3>, loss: Loss) -> Option<Tensor<1>> {
    let canonical = output.canonical.clone()?;
    let implied = canonical_from_pose(
        points,
        output.quaternion.clone(),
        output.translation.clone(),
        output.size.clone(),
    );
    Some(distance(loss, implied, canonical))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar(t: Tensor<1>) -> f64 {
        t.into_data().try_to_vec_as::<f64>().unwrap_or_default()[0]
    }

    fn rows<const D: usize>(values: &[f32], shape: [usize; D], device: &Device) -> Tensor<D> {
        Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
    }

    #[test]
    fn huber_and_norm_values_by_hand() {
        let device = Device::flex();
        let prediction = rows(&[0.5, -2.0, 0.0, 1.0], [2, 2], &device);
        let target = rows(&[0.0, 0.0, 0.0, 0.0], [2, 2], &device);
        // Huber (delta 1): 0.5 * 0.25, 2 - 0.5, 0, 0.5 * 1 -> mean 2.125 / 4.
        let h = scalar(huber(prediction.clone(), target.clone(), 1.0));
        assert!((h - 2.125 / 4.0).abs() < 1e-7, "{h}");
        // Delta 0.1: every |a| is past it but the 0: 0.1 (|a| - 0.05) -> 0.045 + 0.195 + 0.095.
        let small = scalar(huber(prediction.clone(), target.clone(), 0.1));
        assert!((small - 0.335 / 4.0).abs() < 1e-7, "{small}");
        // Delta 3: all quadratic, half the mean square.
        let large = scalar(huber(prediction.clone(), target.clone(), 3.0));
        assert!((large - 0.5 * 5.25 / 4.0).abs() < 1e-7, "{large}");
        // Row norms sqrt(0.25 + 4) and 1, plus the 1e-12 inside the root.
        let n = scalar(mean_norm(prediction, target));
        assert!((n - (4.25f64.sqrt() + 1.0) / 2.0).abs() < 1e-6, "{n}");
    }

    #[test]
    fn training_and_consistency_losses_by_hand() {
        let device = Device::flex();
        // One instance, two points; identity rotation, |s| = 2 (s = (0, 0, 2)).
        let quaternion = rows(&[1.0, 0.0, 0.0, 0.0], [1, 4], &device);
        let translation = rows(&[0.1, 0.0, 0.0], [1, 3], &device);
        let size = rows(&[0.0, 0.0, 2.0], [1, 3], &device);
        let points = rows(&[0.5, 0.2, 0.0, -0.3, 0.0, 0.4], [1, 2, 3], &device);
        // Implied canonical points (p - t) / |s|: (0.2, 0.1, 0) and (-0.2, 0, 0.2).
        let canonical = rows(&[0.2, 0.1, 0.3, -0.2, 0.0, 0.2], [1, 2, 3], &device);
        let output = PoseOutput {
            quaternion: quaternion.clone(),
            translation: translation.clone(),
            size: size.clone(),
            canonical: Some(canonical),
            feature: rows(&[0.0], [1, 1], &device),
        };
        // Only one coordinate disagrees, by 0.3: Huber 0.5 * 0.09 / 6, L2 (0.3 + 0) / 2.
        let huber_loss = scalar(consistency_loss(&output, points.clone(), Loss::OFFICIAL).unwrap());
        assert!((huber_loss - 0.045 / 6.0).abs() < 1e-7, "{huber_loss}");
        let l2 = scalar(consistency_loss(&output, points.clone(), Loss::l2()).unwrap());
        assert!((l2 - (0.3 + 1e-6) / 2.0).abs() < 1e-6, "{l2}");
        // Training loss against targets off by 0.5 in w and 2 in t_x: explicit Huber terms
        // 0.125 / 4 + 1.5 / 3 + 0, implicit as the consistency above (targets = the pose).
        let targets = PoseTargets {
            quaternion: rows(&[0.5, 0.0, 0.0, 0.0], [1, 4], &device),
            translation: rows(&[2.1, 0.0, 0.0], [1, 3], &device),
            size,
        };
        let apart = term_losses(&output, &targets, points.clone(), Loss::OFFICIAL);
        assert!((scalar(apart.quaternion) - 0.125 / 4.0).abs() < 1e-7);
        assert!((scalar(apart.translation) - 1.5 / 3.0).abs() < 1e-7);
        assert_eq!(scalar(apart.size), 0.0);
        let terms = training_loss(&output, &targets, points, Loss::OFFICIAL, 10.0);
        let explicit = 0.125 / 4.0 + 1.5 / 3.0;
        assert!((scalar(terms.explicit) - explicit).abs() < 1e-6);
        // With the targets' pose, the implied points move by t: (p - (2.1, 0, 0)) / 2.
        let implicit = scalar(terms.implicit);
        let by_hand = {
            let q = [0.2, 0.1, 0.3, -0.2, 0.0, 0.2];
            let target = [-0.8, 0.1, 0.0, -1.2, 0.0, 0.2];
            let h = |d: f64| {
                if d.abs() <= 1.0 {
                    0.5 * d * d
                } else {
                    d.abs() - 0.5
                }
            };
            q.iter().zip(target).map(|(a, b)| h(a - b)).sum::<f64>() / 6.0
        };
        assert!((implicit - by_hand).abs() < 1e-6, "{implicit} vs {by_hand}");
        assert!((scalar(terms.total) - (explicit + 10.0 * by_hand)).abs() < 1e-5);
    }
}
