//! The spherical feature pyramid: two encoders (distance and colour maps), their fusion at three
//! scales, and the top-down pyramid to one feature map at half the input grid.

use burn::prelude::*;
use burn::tensor::activation::relu;

use super::layers::SpaConvBn;
use super::resnet::ResNetEncoder;

/// Bilinear upsampling by 2 with aligned corners (`nn.Upsample(scale_factor=2,
/// mode='bilinear', align_corners=True)`), as two products with interpolation matrices.
/// `[B, C, h, w]` -> `[B, C, 2h, 2w]`.
pub fn upsample2(x: Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    let device = x.device();
    let rows = interpolation_matrix(h, &device).unsqueeze::<4>();
    let cols = interpolation_matrix(w, &device)
        .transpose()
        .unsqueeze::<4>();
    rows.matmul(x.matmul(cols))
}

/// The `[2n, n]` matrix of aligned-corner linear interpolation from `n` to `2n` samples: output
/// `i` reads input position `i (n - 1) / (2n - 1)`.
fn interpolation_matrix(n: usize, device: &Device) -> Tensor<2> {
    let values = interpolation_values(n);
    Tensor::from_data(TensorData::new(values, [2 * n, n]), device)
}

/// The values of [`upsample2`]'s `[2n, n]` interpolation matrix, row-major.
pub fn interpolation_values(n: usize) -> Vec<f32> {
    let out = 2 * n;
    let mut values = vec![0.0f32; out * n];
    for i in 0..out {
        let position = if out > 1 {
            i as f64 * (n - 1) as f64 / (out - 1) as f64
        } else {
            0.0
        };
        let low = (position.floor() as usize).min(n - 1);
        let high = (low + 1).min(n - 1);
        let frac = position - low as f64;
        values[i * n + low] += (1.0 - frac) as f32;
        values[i * n + high] += frac as f32;
    }
    values
}

/// The top-down pyramid (official `FPN` with `ds_rate = 2`).
#[derive(Module, Debug)]
pub struct Pyramid {
    /// Lateral layer of the finest fused scale.
    pub lateral_fine: SpaConvBn,
    /// Lateral layer of the middle fused scale.
    pub lateral_middle: SpaConvBn,
    /// The output layer at the finest scale.
    pub output: SpaConvBn,
}

impl Pyramid {
    fn forward(&self, fine: Tensor<4>, middle: Tensor<4>, coarse: Tensor<4>) -> Tensor<4> {
        let middle = relu(self.lateral_middle.linear(middle) + upsample2(coarse));
        let fine = relu(self.lateral_fine.linear(fine) + upsample2(middle));
        self.output.forward(fine)
    }
}

/// The official `SphericalFPN`: the two encoders, the fusion of their scales and the pyramid.
#[derive(Module, Debug)]
pub struct SphericalFpn {
    /// Encoder of the distance map.
    pub distance: ResNetEncoder,
    /// Encoder of the colour map.
    pub colour: ResNetEncoder,
    /// Fusion of the finest scales (`2 widths[0]` -> `widths[1]`).
    pub fuse_fine: SpaConvBn,
    /// Fusion of the middle scales (`2 widths[1]` -> `widths[2]`).
    pub fuse_middle: SpaConvBn,
    /// Fusion of the coarsest scales (`2 widths[3]` -> `widths[3]`).
    pub fuse_coarse: SpaConvBn,
    /// The pyramid (`widths[3]` channels throughout).
    pub pyramid: Pyramid,
}

impl SphericalFpn {
    /// The backbone for inputs of `dis_channels` and `rgb_channels`, encoder `widths` and
    /// `blocks` (four entries each).
    pub fn new(
        dis_channels: usize,
        rgb_channels: usize,
        widths: &[usize],
        blocks: &[usize],
        device: &Device,
    ) -> Self {
        let out = widths[3];
        Self {
            distance: ResNetEncoder::new(dis_channels, widths, blocks, device),
            colour: ResNetEncoder::new(rgb_channels, widths, blocks, device),
            fuse_fine: SpaConvBn::new(2 * widths[0], widths[1], device),
            fuse_middle: SpaConvBn::new(2 * widths[1], widths[2], device),
            fuse_coarse: SpaConvBn::new(2 * widths[3], out, device),
            pyramid: Pyramid {
                lateral_fine: SpaConvBn::new(widths[1], out, device),
                lateral_middle: SpaConvBn::new(widths[2], out, device),
                output: SpaConvBn::new(out, out, device),
            },
        }
    }

    /// Distance `[B, Cd, n, n]` and colour `[B, Cr, n, n]` maps -> features
    /// `[B, widths[3], n/2, n/2]`.
    pub fn forward(&self, dis: Tensor<4>, rgb: Tensor<4>) -> Tensor<4> {
        let d = self.distance.forward(dis);
        let c = self.colour.forward(rgb);
        let fine = self.fuse_fine.forward(Tensor::cat(vec![d.fine, c.fine], 1));
        let middle = self
            .fuse_middle
            .forward(Tensor::cat(vec![d.middle, c.middle], 1));
        let coarse = self
            .fuse_coarse
            .forward(Tensor::cat(vec![d.coarse, c.coarse], 1));
        self.pyramid.forward(fine, middle, coarse)
    }
}
