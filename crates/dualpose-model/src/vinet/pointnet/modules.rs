//! PointNet++'s layers on point features stored as rows `[rows, C]` (instance-major): the
//! shared MLP, multi-scale set abstraction and feature propagation, and the per-point heads.

use burn::module::Param;
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::input::{Grouping, Propagation};
use crate::vinet::layers::Norm;

/// A pointwise layer of the PointNet++ libraries' `SharedMLP`: a 1x1 convolution without bias
/// (Kaiming-normal, fan in), batch normalisation, ReLU.
#[derive(Module, Debug)]
pub struct PointLayer {
    /// The convolution, as a linear map over the channels.
    pub linear: Linear,
    /// Its normalisation.
    pub norm: Norm,
}

impl PointLayer {
    fn new(c_in: usize, c_out: usize, device: &Device) -> Self {
        let std = (2.0 / c_in as f64).sqrt();
        Self {
            linear: LinearConfig::new(c_in, c_out)
                .with_bias(false)
                .with_initializer(Initializer::Normal { mean: 0.0, std })
                .init(device),
            norm: Norm::new(c_out, device),
        }
    }

    /// `[rows, C_in]` -> `[rows, C_out]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        relu(self.norm.forward(self.linear.forward(x)))
    }
}

/// A shared MLP: its layers in order.
#[derive(Module, Debug)]
pub struct SharedMlp {
    /// The layers.
    pub layers: Vec<PointLayer>,
}

impl SharedMlp {
    /// From `c_in` channels through `widths`.
    pub fn new(c_in: usize, widths: &[usize], device: &Device) -> Self {
        let mut c = c_in;
        let layers = widths
            .iter()
            .map(|&w| {
                let layer = PointLayer::new(c, w, device);
                c = w;
                layer
            })
            .collect();
        Self { layers }
    }

    /// `[rows, C_in]` -> `[rows, C_out]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.layers.iter().fold(x, |x, layer| layer.forward(x))
    }
}

/// A multi-scale set-abstraction level (`PointnetSAModuleMSG` with `use_xyz`): per ball size,
/// each neighbour's offset from its centre before its features, the shared MLP, the maximum
/// over the neighbours; the two sizes' features concatenated.
#[derive(Module, Debug)]
pub struct SetAbstraction {
    /// One MLP per ball size.
    pub scales: Vec<SharedMlp>,
}

impl SetAbstraction {
    /// A level over `c_in` channels, both ball sizes through `widths`.
    pub fn new(c_in: usize, widths: &[usize], device: &Device) -> Self {
        Self {
            scales: (0..2)
                .map(|_| SharedMlp::new(c_in + 3, widths, device))
                .collect(),
        }
    }

    /// `[B * N, C]` features of the level below -> `[B * P, 2 C_out]` at its centres.
    pub fn forward(&self, features: Tensor<2>, groupings: &[Grouping; 2]) -> Tensor<2> {
        let pooled = self
            .scales
            .iter()
            .zip(groupings)
            .map(|(mlp, g)| {
                let neighbours = features.clone().select(0, g.rows.clone());
                let x = mlp.forward(Tensor::cat(vec![g.offsets.clone(), neighbours], 1));
                let [rows, c] = x.dims();
                let centres = rows / g.samples;
                x.reshape([centres, g.samples, c])
                    .max_dim(1)
                    .reshape([centres, c])
            })
            .collect();
        Tensor::cat(pooled, 1)
    }
}

/// Feature propagation (`PointnetFPModule`): the level above's features interpolated at the
/// level below's points from their three nearest, concatenated before the level below's own
/// features, through a shared MLP.
#[derive(Module, Debug)]
pub struct FeaturePropagation {
    /// The MLP.
    pub mlp: SharedMlp,
}

impl FeaturePropagation {
    /// A module over `c_in` channels (above and below together) through `widths`.
    pub fn new(c_in: usize, widths: &[usize], device: &Device) -> Self {
        Self {
            mlp: SharedMlp::new(c_in, widths, device),
        }
    }

    /// `[B * N_above, C_a]` and `[B * N_below, C_b]` -> `[B * N_below, C_out]`.
    pub fn forward(&self, above: Tensor<2>, below: Tensor<2>, p: &Propagation) -> Tensor<2> {
        let [rows, _] = below.dims();
        let c = above.dims()[1];
        let interpolated = (above.select(0, p.rows.clone()).reshape([rows, 3, c])
            * p.weights.clone())
        .sum_dim(1)
        .reshape([rows, c]);
        self.mlp.forward(Tensor::cat(vec![interpolated, below], 1))
    }
}

/// A per-point head of `model/PN2.py`: two 1x1 convolutions with bias, batch normalisation and
/// ReLU, dropout (by a mask the caller draws, [`super::TsInput::dropout`]), and the output
/// convolution (PyTorch's default initialisation, which Burn's linear default equals).
#[derive(Module, Debug)]
pub struct PointHead {
    /// The hidden layers.
    pub hidden: Vec<Linear>,
    /// Their normalisation.
    pub norms: Vec<Norm>,
    /// The output layer.
    pub output: Linear,
}

impl PointHead {
    /// A head from `c_in` channels through `hidden` to `c_out`; `zero_bias` zeroes the output
    /// bias (the translation head's official initialisation).
    pub fn new(
        c_in: usize,
        hidden: [usize; 2],
        c_out: usize,
        zero_bias: bool,
        device: &Device,
    ) -> Self {
        let mut output = LinearConfig::new(hidden[1], c_out).init(device);
        if zero_bias {
            output.bias = Some(Param::from_tensor(Tensor::zeros([c_out], device)));
        }
        Self {
            hidden: vec![
                LinearConfig::new(c_in, hidden[0]).init(device),
                LinearConfig::new(hidden[0], hidden[1]).init(device),
            ],
            norms: vec![Norm::new(hidden[0], device), Norm::new(hidden[1], device)],
            output,
        }
    }

    /// `[rows, C_in]` -> `[rows, C_out]`; `dropout` multiplies the last hidden layer (`[rows,
    /// hidden[1]]`: 0 for a dropped unit, `1 / (1 - p)` for a kept one).
    pub fn forward(&self, x: Tensor<2>, dropout: Option<&Tensor<2>>) -> Tensor<2> {
        let x = self
            .hidden
            .iter()
            .zip(&self.norms)
            .fold(x, |x, (linear, norm)| relu(norm.forward(linear.forward(x))));
        let x = match dropout {
            Some(mask) => x * mask.clone(),
            None => x,
        };
        self.output.forward(x)
    }
}
