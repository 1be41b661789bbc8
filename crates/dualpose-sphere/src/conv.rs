//! Zonal spectral spherical convolution (SCONV) with bias and optional per-channel PReLU, exactly
//! as DualPoseNet runs it: forward transform, per-degree channel mixing with filters interpolated
//! from `K = min(anchors, L)` anchors, inverse transform onto the same grid, bias, PReLU.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::Distribution;

use crate::SphereError;
use crate::prelu::{ChannelPrelu, ChannelPreluConfig};
use crate::tables;
use crate::transform::{SphereTransform, TransformKind, constant};

/// Configuration of [`SphericalConv`].
#[derive(Config, Debug)]
pub struct SphericalConvConfig {
    /// Grid size `n` of the input (and output) maps.
    pub grid: usize,
    /// Input channels.
    pub channels_in: usize,
    /// Output channels.
    pub channels_out: usize,
    /// Filter anchors; the layer uses `min(anchors, n/2)`.
    #[config(default = 8)]
    pub anchors: usize,
    /// Transform implementation.
    #[config(default = "TransformKind::Auto")]
    pub transform: TransformKind,
    /// Apply a per-channel PReLU after the bias.
    #[config(default = true)]
    pub prelu: bool,
    /// Initial PReLU slope.
    #[config(default = 0.1)]
    pub prelu_init: f64,
}

impl SphericalConvConfig {
    /// Validates the configuration.
    pub fn validate(&self) -> Result<(), SphereError> {
        tables::check_grid(self.grid)?;
        if self.channels_in == 0 {
            return Err(SphereError::ZeroChannels {
                what: "channels_in",
            });
        }
        if self.channels_out == 0 {
            return Err(SphereError::ZeroChannels {
                what: "channels_out",
            });
        }
        let bandwidth = self.grid / 2;
        let anchors = tables::effective_anchors(self.anchors, bandwidth);
        if anchors < 2 {
            return Err(SphereError::InvalidAnchors { anchors, bandwidth });
        }
        Ok(())
    }

    /// Creates the layer with its own transform tables.
    pub fn init(&self, device: &Device) -> Result<SphericalConv, SphereError> {
        self.validate()?;
        let transform = SphereTransform::new(self.grid, self.transform, device)?;
        self.init_with_transform(transform, device)
    }

    /// Creates the layer sharing existing transform tables (tensors are reference-counted, so
    /// layers of one resolution can use one copy). The transform's grid must equal `grid`.
    pub fn init_with_transform(
        &self,
        transform: SphereTransform,
        device: &Device,
    ) -> Result<SphericalConv, SphereError> {
        self.validate()?;
        if transform.grid() != self.grid {
            return Err(SphereError::InvalidGrid(transform.grid()));
        }
        let bandwidth = self.grid / 2;
        let anchors = tables::effective_anchors(self.anchors, bandwidth);
        let interpolation = tables::anchor_interpolation(anchors, bandwidth)?;
        let factors = tables::degree_factors(bandwidth);
        // degree_kernel[l, kappa] = 2 pi sqrt(4 pi / (2l+1)) * M[kappa, l]
        let mut degree_kernel = vec![0.0; bandwidth * anchors];
        for l in 0..bandwidth {
            for kappa in 0..anchors {
                degree_kernel[l * anchors + kappa] =
                    factors[l] * interpolation[kappa * bandwidth + l];
            }
        }
        let std = tables::init_std(self.grid, self.channels_in);
        let weight = truncated_normal([self.channels_in, anchors, self.channels_out], std, device);
        Ok(SphericalConv {
            weight: Param::from_tensor(weight),
            bias: Param::from_tensor(Tensor::zeros([self.channels_out], device)),
            prelu: self.prelu.then(|| {
                ChannelPreluConfig::new(self.channels_out)
                    .with_alpha_init(self.prelu_init)
                    .init(device)
            }),
            degree_kernel: constant(&degree_kernel, [bandwidth, anchors], device),
            transform,
        })
    }
}

/// Normal samples with standard deviation `std`, redrawn until all lie within `+-2 std`
/// (TensorFlow's `truncated_normal`). Uses the device RNG, so `device.seed` makes it reproducible.
pub fn truncated_normal<const D: usize>(shape: [usize; D], std: f64, device: &Device) -> Tensor<D> {
    let bound = 2.0 * std;
    let mut values = Tensor::<D>::random(shape, Distribution::Normal(0.0, std), device);
    // The chance that one value needs more than 64 redraws is 0.0455^64; clamp as a last resort.
    for _ in 0..64 {
        let outside = values.clone().abs().greater_elem(bound);
        if !outside.clone().any().into_scalar::<bool>() {
            return values;
        }
        let fresh = Tensor::<D>::random(shape, Distribution::Normal(0.0, std), device);
        values = values.mask_where(outside, fresh);
    }
    values.clamp(-bound, bound)
}

/// One SCONV block: `[n, n, B, C_in]` -> `[n, n, B, C_out]`.
#[derive(Module, Debug)]
pub struct SphericalConv {
    /// Anchor weights `[C_in, K, C_out]` (the official layout).
    pub weight: Param<Tensor<3>>,
    /// Spatial bias `[C_out]`.
    pub bias: Param<Tensor<1>>,
    /// Optional per-channel PReLU.
    pub prelu: Option<ChannelPrelu>,
    /// Constant `[L, K]`: Funk-Hecke factor times the anchor interpolation.
    degree_kernel: Tensor<2>,
    /// Transform tables (constants).
    transform: SphereTransform,
}

impl SphericalConv {
    /// Grid size of the input and output.
    pub fn grid(&self) -> usize {
        self.transform.grid()
    }

    /// The transform in use.
    pub fn transform(&self) -> &SphereTransform {
        &self.transform
    }

    /// Per-degree kernel `K_l[c_in, c_out] = 2 pi sqrt(4 pi/(2l+1)) sum_kappa M[kappa, l] W[c_in, kappa, c_out]`,
    /// `[L, C_in, C_out]`.
    pub fn degree_kernels(&self) -> Tensor<3> {
        let [c_in, anchors, c_out] = self.weight.dims();
        let [bandwidth, _] = self.degree_kernel.dims();
        let w = self
            .weight
            .val()
            .swap_dims(0, 1) // [K, C_in, C_out]
            .reshape([anchors, c_in * c_out]);
        self.degree_kernel
            .clone()
            .matmul(w) // [L, C_in*C_out]
            .reshape([bandwidth, c_in, c_out])
    }

    /// The linear part (transform, mixing, inverse transform, bias) without the PReLU.
    /// `[n, n, B, C_in]` -> `[n, n, B, C_out]`.
    pub fn forward_linear(&self, x: Tensor<4>) -> Tensor<4> {
        let [c_out] = self.bias.dims();
        let spectrum = self.transform.analysis(x);
        let mixed = self.transform.mix(spectrum, self.degree_kernels());
        self.transform.synthesis(mixed) + self.bias.val().reshape([1, 1, 1, c_out])
    }

    /// `[n, n, B, C_in]` -> `[n, n, B, C_out]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = self.forward_linear(x);
        match &self.prelu {
            Some(prelu) => prelu.forward(y),
            None => y,
        }
    }
}
