//! The explicit decoder Psi_exp and the implicit decoder Psi_im.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;

use crate::config::DualPoseNetConfig;
use crate::encoder::{dense, dense_stack};

/// One explicit head: hidden FCs with leaky ReLU, then a linear output.
#[derive(Module, Debug)]
pub struct ExplicitHead {
    /// Hidden layers.
    pub hidden: Vec<Linear>,
    /// Linear output layer.
    pub output: Linear,
}

impl ExplicitHead {
    /// A head of `d_out` outputs for each of `blocks` objects (1: one shared head).
    fn new(d_in: usize, hidden: &[usize], d_out: usize, blocks: usize, device: &Device) -> Self {
        let (layers, width) = dense_stack(d_in, hidden, device);
        Self {
            hidden: layers,
            output: dense(width, d_out * blocks, width, true, device),
        }
    }

    /// `[B, D]` -> `[B, d_out]`; with per-object blocks, each instance's block of its one-hot
    /// row in `objects` `[B, blocks]`.
    pub fn forward(&self, f: Tensor<2>, slope: f64, objects: Option<&Tensor<2>>) -> Tensor<2> {
        let mut h = f;
        for layer in &self.hidden {
            h = leaky_relu(layer.forward(h), slope);
        }
        let out = self.output.forward(h);
        match objects {
            Some(rows) => {
                let [batch, _] = out.dims();
                let chosen = select_block(out.unsqueeze_dim::<3>(1), rows); // [B, 1, d_out]
                let [_, _, d] = chosen.dims();
                chosen.reshape([batch, d])
            }
            None => out,
        }
    }
}

/// The block of each instance: `out` `[B, N, K * d]` holds K blocks of d values per row;
/// `rows` `[B, K]` is one-hot -> `[B, N, d]`, every row's block of its instance's object.
pub fn select_block(out: Tensor<3>, rows: &Tensor<2>) -> Tensor<3> {
    let [batch, n, width] = out.dims();
    let [_, blocks] = rows.dims();
    let d = width / blocks.max(1);
    let blocked = out.reshape([batch, n, blocks, d]);
    let chosen = rows.clone().unsqueeze_dim::<3>(1).unsqueeze_dim::<4>(3); // [B, 1, K, 1]
    (blocked * chosen).sum_dim(2).reshape([batch, n, d])
}

/// Psi_exp: rotation (quaternion w, x, y, z), translation and size heads.
#[derive(Module, Debug)]
pub struct ExplicitDecoder {
    /// Rotation head (4 outputs, normalised).
    pub rotation: ExplicitHead,
    /// Translation head (relative to the point centroid, metres).
    pub translation: ExplicitHead,
    /// Size head (metric extents).
    pub size: ExplicitHead,
    /// Leaky-ReLU slope.
    pub leaky_slope: f64,
}

impl ExplicitDecoder {
    /// Builds the decoder of `config`.
    pub fn new(config: &DualPoseNetConfig, device: &Device) -> Self {
        let d = config.feature_dim();
        let (hidden, blocks) = (&config.head_hidden, config.head_blocks());
        Self {
            rotation: ExplicitHead::new(d, hidden, 4, blocks, device),
            translation: ExplicitHead::new(d, hidden, 3, blocks, device),
            size: ExplicitHead::new(d, hidden, 3, blocks, device),
            leaky_slope: config.leaky_slope,
        }
    }

    /// f `[B, D]` -> (q `[B, 4]` = v / (|v| + 1e-10), t `[B, 3]`, s `[B, 3]`); with per-object
    /// heads, each instance's head of its one-hot row in `objects` `[B, K]`.
    pub fn forward(
        &self,
        f: Tensor<2>,
        objects: Option<&Tensor<2>>,
    ) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
        let slope = self.leaky_slope;
        let v = self.rotation.forward(f.clone(), slope, objects);
        let norm = v.clone().powi_scalar(2).sum_dim(1).sqrt() + 1e-10;
        let q = v / norm;
        (
            q,
            self.translation.forward(f.clone(), slope, objects),
            self.size.forward(f, slope, objects),
        )
    }
}

/// Psi_im: a per-point MLP on `[p; f]` whose first layer is split as `W_p p + (W_f f + b)`, so
/// that `W_f f + b` is computed once per instance (network-spec section 9.4).
#[derive(Module, Debug)]
pub struct ImplicitDecoder {
    /// `W_p`: `[3, h1]`, no bias.
    pub first_point: Linear,
    /// `W_f` and `b`: `[D, h1]`.
    pub first_feature: Linear,
    /// Further hidden layers.
    pub hidden: Vec<Linear>,
    /// Linear output to 3 canonical coordinates.
    pub output: Linear,
    /// Leaky-ReLU slope.
    pub leaky_slope: f64,
}

impl ImplicitDecoder {
    /// Builds the decoder of `config`; `None` when `config.implicit` is false.
    pub fn new(config: &DualPoseNetConfig, device: &Device) -> Option<Self> {
        if !config.implicit {
            return None;
        }
        let d = config.feature_dim();
        let widths = &config.implicit_hidden;
        let h1 = *widths.first()?;
        // Glorot bounds of the official concatenated layer (fan_in = 3 + D) for both blocks.
        let first_point = dense(3, h1, 3 + d, false, device);
        let first_feature = dense(d, h1, 3 + d, true, device);
        let (hidden, width) = dense_stack(h1, &widths[1..], device);
        Some(Self {
            first_point,
            first_feature,
            hidden,
            output: dense(width, 3 * config.head_blocks(), width, true, device),
            leaky_slope: config.leaky_slope,
        })
    }

    fn tail(&self, mut h: Tensor<3>) -> Tensor<3> {
        for layer in &self.hidden {
            h = leaky_relu(layer.forward(h), self.leaky_slope);
        }
        self.output.forward(h)
    }

    /// points `[B, N, 3]`, f `[B, D]` -> canonical coordinates `[B, N, 3]`; with per-object
    /// heads, each instance's output block of its one-hot row in `objects` `[B, K]`.
    pub fn forward(
        &self,
        points: Tensor<3>,
        f: Tensor<2>,
        objects: Option<&Tensor<2>>,
    ) -> Tensor<3> {
        let per_instance = self.first_feature.forward(f).unsqueeze_dim::<3>(1); // [B, 1, h1]
        let h = leaky_relu(
            self.first_point.forward(points) + per_instance,
            self.leaky_slope,
        ); // [B, N, h1]
        let out = self.tail(h); // [B, N, 3 K]
        match objects {
            Some(rows) => select_block(out, rows),
            None => out,
        }
    }

    /// The official form, for testing: the concatenated `[B, N, 3 + D]` input times the stacked
    /// `[W_p; W_f]` weight. Identical to [`ImplicitDecoder::forward`] up to rounding.
    pub fn forward_concatenated(&self, points: Tensor<3>, f: Tensor<2>) -> Tensor<3> {
        let [batch, n, _] = points.dims();
        let [_, d] = f.dims();
        let expanded = f.unsqueeze_dim::<3>(1).expand([batch, n, d]);
        let input = Tensor::cat(vec![points, expanded], 2); // [B, N, 3 + D]
        let weight = Tensor::cat(
            vec![
                self.first_point.weight.val(),
                self.first_feature.weight.val(),
            ],
            0,
        ); // [3 + D, h1]
        let mut h = input.matmul(weight.unsqueeze::<3>());
        if let Some(b) = &self.first_feature.bias {
            h = h + b.val().unsqueeze::<3>();
        }
        self.tail(leaky_relu(h, self.leaky_slope))
    }
}
