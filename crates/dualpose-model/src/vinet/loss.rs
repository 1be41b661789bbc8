//! VI-Net's training loss (official `model/loss.py` and `Loss` in `model/VI_Net.py`): the
//! sigmoid focal loss of each bin classifier, weighted, plus the L1 loss of the rotation.

use burn::prelude::*;
use burn::tensor::activation::sigmoid;

use super::VINetOutput;
use super::target::RotationTarget;
use super::viewpoint::ViewpointBins;

/// The official weight of the viewpoint loss (`loss.vp_weight`).
pub const VIEWPOINT_WEIGHT: f64 = 100.0;

/// The focal loss's focusing exponent and class balance (official `gamma`, `alpha`).
const GAMMA: i32 = 2;
const ALPHA: f64 = 0.5;

/// The targets of a batch, on the device.
#[derive(Debug, Clone)]
pub struct VINetTargets {
    /// Rotations in the network's axis order, `[B, 3, 3]`.
    pub rotation: Tensor<3>,
    /// One-hot azimuth bins, `[B, m]`.
    pub azimuth: Tensor<2>,
    /// One-hot colatitude bins, `[B, m]`.
    pub colatitude: Tensor<2>,
}

impl VINetTargets {
    /// The targets of `targets` on `m` bins.
    pub fn new(targets: &[RotationTarget], m: usize, device: &Device) -> Self {
        let b = targets.len();
        let rotation: Vec<f32> = targets
            .iter()
            .flat_map(|t| t.rotation.into_iter().flatten().map(|v| v as f32))
            .collect();
        let one_hot = |bin: fn(&ViewpointBins) -> usize| {
            let mut values = vec![0.0f32; b * m];
            for (i, t) in targets.iter().enumerate() {
                values[i * m + bin(&t.bins).min(m - 1)] = 1.0;
            }
            Tensor::<2>::from_data(TensorData::new(values, [b, m]), device)
        };
        Self {
            rotation: Tensor::from_data(TensorData::new(rotation, [b, 3, 3]), device),
            azimuth: one_hot(|b| b.azimuth),
            colatitude: one_hot(|b| b.colatitude),
        }
    }
}

/// The named terms of the loss, each a `[1]` tensor.
#[derive(Debug, Clone)]
pub struct VINetLosses {
    /// `weight (azimuth + colatitude) + in_plane`: what training differentiates.
    pub total: Tensor<1>,
    /// The azimuth classifier's focal loss.
    pub azimuth: Tensor<1>,
    /// The colatitude classifier's focal loss.
    pub colatitude: Tensor<1>,
    /// The L1 loss of the full rotation (mean over the nine entries and the batch).
    pub rotation: Tensor<1>,
}

/// The sigmoid focal loss (gamma 2, alpha 1/2) of `logits` against 0/1 `targets`, averaged
/// over every entry: `(1 - p_t)^2 alpha_t CE`, with the cross-entropy in its stable form
/// `max(x, 0) - x t + log(1 + exp(-|x|))`.
pub fn sigmoid_focal_loss(logits: Tensor<2>, targets: Tensor<2>) -> Tensor<1> {
    let cross_entropy = logits.clone().clamp_min(0.0) - logits.clone() * targets.clone()
        + logits.clone().abs().neg().exp().log1p();
    let p = sigmoid(logits);
    let p_t = targets.clone() * p.clone() + (targets.clone().neg() + 1.0) * (p.neg() + 1.0);
    let modulating = (p_t.neg() + 1.0).powi_scalar(GAMMA);
    let balance = targets.clone() * ALPHA + (targets.neg() + 1.0) * (1.0 - ALPHA);
    (modulating * balance * cross_entropy).mean()
}

/// The training loss of `output` against `targets`, the viewpoint terms weighted by `weight`
/// ([`VIEWPOINT_WEIGHT`] officially).
pub fn vinet_loss(output: &VINetOutput, targets: &VINetTargets, weight: f64) -> VINetLosses {
    let azimuth = sigmoid_focal_loss(output.azimuth_logits.clone(), targets.azimuth.clone());
    let colatitude =
        sigmoid_focal_loss(output.colatitude_logits.clone(), targets.colatitude.clone());
    let rotation = (output.rotation.clone() - targets.rotation.clone())
        .abs()
        .mean();
    let total = (azimuth.clone() + colatitude.clone()) * weight + rotation.clone();
    VINetLosses {
        total,
        azimuth,
        colatitude,
        rotation,
    }
}
