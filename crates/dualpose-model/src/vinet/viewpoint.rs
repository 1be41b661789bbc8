//! The V-branch: the viewpoint (the direction of the object's canonical up axis in the camera
//! frame) as two classifications over the feature sphere's columns (azimuth) and rows
//! (colatitude).

use std::f64::consts::PI;

use burn::nn::conv::{Conv1d, Conv2d};
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::layers::{Norm, conv2d, pointwise_conv1d};

/// One 1-D classifier over the bins: pointwise convolutions with normalisation and ReLU, then a
/// pointwise output with bias (one logit per bin).
#[derive(Module, Debug)]
pub struct BinClassifier {
    /// Hidden pointwise convolutions (no bias).
    pub hidden: Vec<Conv1d>,
    /// Their normalisations.
    pub norms: Vec<Norm>,
    /// The output (one channel, with bias).
    pub output: Conv1d,
}

impl BinClassifier {
    fn new(c_in: usize, hidden: &[usize], device: &Device) -> Self {
        let mut width = c_in;
        let mut convs = Vec::with_capacity(hidden.len());
        let mut norms = Vec::with_capacity(hidden.len());
        for &h in hidden {
            convs.push(pointwise_conv1d(width, h, false, device));
            norms.push(Norm::new(h, device));
            width = h;
        }
        Self {
            hidden: convs,
            norms,
            output: pointwise_conv1d(width, 1, true, device),
        }
    }

    /// `[B, E, bins]` -> logits `[B, bins]`.
    fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let mut x = x;
        for (conv, norm) in self.hidden.iter().zip(&self.norms) {
            x = relu(norm.forward(conv.forward(x)));
        }
        let [b, _, n] = x.dims();
        self.output.forward(x).reshape([b, n])
    }
}

/// The official `V_Branch` (one class: the rotation is category-agnostic).
#[derive(Module, Debug)]
pub struct ViewpointBranch {
    /// Pointwise embedding convolutions (no bias).
    pub embed: Vec<Conv2d>,
    /// Their normalisations.
    pub embed_norms: Vec<Norm>,
    /// Classifier of the azimuth bin (over columns, after the maximum over rows).
    pub azimuth: BinClassifier,
    /// Classifier of the colatitude bin (over rows, after the maximum over columns).
    pub colatitude: BinClassifier,
}

impl ViewpointBranch {
    /// The branch on `c_in`-channel features: embedding widths `embed`, classifier widths
    /// `hidden`.
    pub fn new(c_in: usize, embed: &[usize], hidden: &[usize], device: &Device) -> Self {
        let mut width = c_in;
        let mut convs = Vec::with_capacity(embed.len());
        let mut norms = Vec::with_capacity(embed.len());
        for &e in embed {
            convs.push(conv2d(width, e, 1, 1, device));
            norms.push(Norm::new(e, device));
            width = e;
        }
        Self {
            embed: convs,
            embed_norms: norms,
            azimuth: BinClassifier::new(width, hidden, device),
            colatitude: BinClassifier::new(width, hidden, device),
        }
    }

    /// Features `[B, C, m, m]` -> (azimuth logits `[B, m]`, colatitude logits `[B, m]`).
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        let mut x = x;
        for (conv, norm) in self.embed.iter().zip(&self.embed_norms) {
            x = relu(norm.forward(conv.forward(x)));
        }
        let [b, e, rows, cols] = x.dims();
        let over_rows = x.clone().max_dim(2).reshape([b, e, cols]);
        let over_cols = x.max_dim(3).reshape([b, e, rows]);
        (
            self.azimuth.forward(over_rows),
            self.colatitude.forward(over_cols),
        )
    }
}

/// A viewpoint bin pair: azimuth bin (column) and colatitude bin (row) of an `m x m` sphere.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ViewpointBins {
    /// Azimuth bin, `0..m`.
    pub azimuth: usize,
    /// Colatitude bin, `0..m`.
    pub colatitude: usize,
}

impl ViewpointBins {
    /// The bins of the largest logits, per instance (ties: the first bin, as `torch.max`).
    pub fn predicted(azimuth: Tensor<2>, colatitude: Tensor<2>) -> Vec<ViewpointBins> {
        let argmax = |logits: Tensor<2>| -> Vec<usize> {
            let [b, n] = logits.dims();
            let values = logits
                .into_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .unwrap_or_default();
            (0..b)
                .map(|i| {
                    let row = &values[i * n..(i + 1) * n];
                    let mut best = 0;
                    for (j, &v) in row.iter().enumerate() {
                        if v > row[best] {
                            best = j;
                        }
                    }
                    best
                })
                .collect()
        };
        argmax(azimuth)
            .into_iter()
            .zip(argmax(colatitude))
            .map(|(azimuth, colatitude)| ViewpointBins {
                azimuth,
                colatitude,
            })
            .collect()
    }

    /// The viewpoint rotation of the bin centres on an `m x m` sphere, `R_z(rho) R_y(phi)` with
    /// `rho = (azimuth + 1/2) 2 pi / m` and `phi = (colatitude + 1/2) pi / m`: its third column is
    /// the bin centre's direction. Row-major.
    pub fn rotation(&self, m: usize) -> [[f64; 3]; 3] {
        let rho = (self.azimuth as f64 + 0.5) * 2.0 * PI / m as f64;
        let phi = (self.colatitude as f64 + 0.5) * PI / m as f64;
        let (sr, cr) = rho.sin_cos();
        let (sp, cp) = phi.sin_cos();
        [
            [cr * cp, -sr, cr * sp],
            [sr * cp, cr, sr * sp],
            [-sp, 0.0, cp],
        ]
    }
}

/// The viewpoint rotations of `bins` as a tensor `[B, 3, 3]` (constant, no gradient).
pub fn viewpoint_rotations(bins: &[ViewpointBins], m: usize, device: &Device) -> Tensor<3> {
    let values: Vec<f32> = bins
        .iter()
        .flat_map(|b| b.rotation(m).into_iter().flatten().map(|v| v as f32))
        .collect();
    Tensor::from_data(TensorData::new(values, [bins.len(), 3, 3]), device)
}
