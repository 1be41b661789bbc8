//! Training and refinement losses.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::model::PoseOutput;
use crate::rotation::quaternion_to_matrix;

/// Which loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Huber (delta 1), mean over elements per term: the official code.
    #[default]
    Huber,
    /// The paper's Eq. 6-8: unsquared Euclidean norms averaged over the batch (and points).
    L2,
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

/// Mean Huber (delta 1) of `prediction - target` over all elements.
pub fn huber<const D: usize>(prediction: Tensor<D>, target: Tensor<D>) -> Tensor<1> {
    let a = (prediction - target).abs();
    let quadratic = a.clone().clamp_max(1.0);
    let linear = a - quadratic.clone();
    (quadratic.powi_scalar(2) * 0.5 + linear).mean()
}

/// Mean over all rows of the last axis of `sqrt(sum e^2 + 1e-12)`.
pub fn mean_norm<const D: usize>(prediction: Tensor<D>, target: Tensor<D>) -> Tensor<1> {
    ((prediction - target).powi_scalar(2).sum_dim(D - 1) + 1e-12)
        .sqrt()
        .mean()
}

fn distance<const D: usize>(kind: LossKind, prediction: Tensor<D>, target: Tensor<D>) -> Tensor<1> {
    match kind {
        LossKind::Huber => huber(prediction, target),
        LossKind::L2 => mean_norm(prediction, target),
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
    kind: LossKind,
    lambda: f64,
) -> LossTerms {
    let explicit = match kind {
        LossKind::Huber => {
            huber(output.quaternion.clone(), targets.quaternion.clone())
                + huber(output.translation.clone(), targets.translation.clone())
                + huber(output.size.clone(), targets.size.clone())
        }
        LossKind::L2 => {
            mean_norm(output.quaternion.clone(), targets.quaternion.clone())
                + mean_norm(output.translation.clone(), targets.translation.clone())
                + mean_norm(output.size.clone(), targets.size.clone())
        }
    };
    let implicit = match &output.canonical {
        Some(canonical) => {
            let target = canonical_from_pose(
                points,
                targets.quaternion.clone(),
                targets.translation.clone(),
                targets.size.clone(),
            );
            distance(kind, canonical.clone(), target)
        }
        None => explicit.zeros_like(),
    };
    LossTerms {
        total: explicit.clone() + implicit.clone() * lambda,
        explicit,
        implicit,
    }
}

/// The refinement loss: the disagreement between the implicit decoder's canonical points and
/// those implied by the explicit pose. `None` without an implicit decoder.
pub fn consistency_loss(
    output: &PoseOutput,
    points: Tensor<3>,
    kind: LossKind,
) -> Option<Tensor<1>> {
    let canonical = output.canonical.clone()?;
    let implied = canonical_from_pose(
        points,
        output.quaternion.clone(),
        output.translation.clone(),
        output.size.clone(),
    );
    Some(distance(kind, implied, canonical))
}
