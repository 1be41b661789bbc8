//! VI-Net's translation-and-size network (the official `model/PN2.py`, trained as its own stage
//! as the official `--mode ts`): PointNet++ MSG over the points centred by their mean and their
//! colours, then per point a translation offset (added to the point, averaged over the points)
//! and a size for every category (averaged, the instance's category kept).
//!
//! - [`config`]: [`TsNetConfig`] (the official sizes, [`TsNetConfig::small`]).
//! - [`input`]: [`TsInput`], the points with every neighbourhood precomputed on the host.
//! - [`modules`]: the shared MLP, set abstraction, feature propagation and the heads.

pub mod config;
pub mod input;
pub mod modules;

use burn::prelude::*;

pub use config::TsNetConfig;
pub use input::TsInput;

use crate::ModelError;
use modules::{FeaturePropagation, PointHead, SetAbstraction};

/// What the network estimates for a batch.
#[derive(Debug, Clone)]
pub struct TsOutput {
    /// Translation relative to the points' mean, metres, `[B, 3]`.
    pub translation: Tensor<2>,
    /// Size (the box's extents), metres, `[B, 3]`.
    pub size: Tensor<2>,
}

/// The translation-and-size network.
#[derive(Module, Debug)]
pub struct TsNet {
    /// The set-abstraction levels, from the input points up.
    pub abstraction: Vec<SetAbstraction>,
    /// The feature-propagation modules, from the input points' level up.
    pub propagation: Vec<FeaturePropagation>,
    /// The translation head.
    pub translation: PointHead,
    /// The size head (three values per category).
    pub size: PointHead,
    /// Categories.
    pub classes: usize,
}

impl TsNetConfig {
    /// Builds the network with the official initialisation.
    pub fn init(&self, device: &Device) -> Result<TsNet, ModelError> {
        self.validate()?;
        let channels = self.level_channels();
        let abstraction = self
            .abstraction
            .iter()
            .zip(&channels)
            .map(|(widths, &c)| SetAbstraction::new(c, widths, device))
            .collect();
        // The top level's features come down first: module l takes level l + 1's output (the
        // top level's own, or module l + 1's) beside level l's.
        let levels = self.centres.len();
        let mut above = channels[levels];
        let mut propagation: Vec<FeaturePropagation> = (0..levels)
            .rev()
            .map(|l| {
                let module =
                    FeaturePropagation::new(above + channels[l], &self.propagation[l], device);
                above = self.propagation[l].last().copied().unwrap_or(0);
                module
            })
            .collect();
        propagation.reverse();
        let c = self.point_features();
        let head = |out, zero_bias| PointHead::new(c, self.head_hidden, out, zero_bias, device);
        Ok(TsNet {
            abstraction,
            propagation,
            translation: head(3, true),
            size: head(3 * self.classes, false),
            classes: self.classes,
        })
    }

    /// Builds the network with weights drawn from `seed` on the host, as
    /// [`crate::VINetConfig::init_seeded`].
    pub fn init_seeded(&self, seed: u64, device: &Device) -> Result<TsNet, ModelError> {
        crate::model::init_on_host(seed, device, |host| self.init(host))
    }
}

impl TsNet {
    /// The per-point features the heads read, `[B * N, C]`.
    pub fn point_features(&self, input: &TsInput) -> Tensor<2> {
        let mut levels = vec![input.features.clone()];
        for (sa, groupings) in self.abstraction.iter().zip(&input.groupings) {
            let below = levels
                .last()
                .cloned()
                .unwrap_or_else(|| input.features.clone());
            levels.push(sa.forward(below, groupings));
        }
        let mut above = levels.pop().unwrap_or_else(|| input.features.clone());
        for (l, fp) in self.propagation.iter().enumerate().rev() {
            above = fp.forward(above, levels[l].clone(), &input.propagations[l]);
        }
        above
    }

    /// Runs the network.
    pub fn forward(&self, input: &TsInput) -> TsOutput {
        let [b, n, _] = input.points.dims();
        let features = self.point_features(input);
        let [t_mask, s_mask] = match &input.dropout {
            Some([t, s]) => [Some(t), Some(s)],
            None => [None, None],
        };
        let offsets = self
            .translation
            .forward(features.clone(), t_mask)
            .reshape([b, n, 3]);
        let translation = (offsets + input.points.clone()).mean_dim(1).reshape([b, 3]);
        let k = self.classes;
        let sizes = self
            .size
            .forward(features, s_mask)
            .reshape([b, n, k, 3])
            .mean_dim(1)
            .reshape([b * k, 3]);
        let device = sizes.device();
        let rows =
            Tensor::<1, Int>::arange(0..b as i64, &device) * (k as i64) + input.classes.clone();
        TsOutput {
            translation,
            size: sizes.select(0, rows),
        }
    }
}

/// The named terms of the loss, each `[1]`.
#[derive(Debug, Clone)]
pub struct TsLosses {
    /// `translation + size` (the official weights are 1 and 1).
    pub total: Tensor<1>,
    /// L1 of the translation (mean over the batch and the axes).
    pub translation: Tensor<1>,
    /// L1 of the size.
    pub size: Tensor<1>,
}

/// The official loss (`Loss` in `model/PN2.py`) of `output` against the targets `[B, 3]`.
pub fn ts_loss(output: &TsOutput, translation: Tensor<2>, size: Tensor<2>) -> TsLosses {
    let translation = (output.translation.clone() - translation).abs().mean();
    let size = (output.size.clone() - size).abs().mean();
    TsLosses {
        total: translation.clone() + size.clone(),
        translation,
        size,
    }
}
