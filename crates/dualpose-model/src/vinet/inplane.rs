//! The I-branch: the feature sphere resampled in the frame of the viewpoint, convolutions down to
//! one vector, and the in-plane rotation from its 6D representation.

use std::collections::HashMap;
use std::f64::consts::PI;
use std::sync::{Arc, Mutex, OnceLock};

use burn::nn::conv::Conv2d;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use dualpose_geometry::neighbourhood::three_nearest;

use super::layers::{Norm, padded_conv2d};
use super::viewpoint::ViewpointBins;

/// The three nearest rotated grid points of every grid point and their normalised
/// inverse-distance weights: how the official `three_nn` / `three_interpolate` resample an
/// `m x m` feature sphere under a viewpoint rotation.
#[derive(Debug, Clone, PartialEq)]
pub struct ResampleTable {
    /// For grid point `u` (row-major, `u = row * m + column`), its neighbours `3u..3u + 3`.
    pub index: Vec<usize>,
    /// Their weights `(1 / (d + 1e-8)) / sum`, in the same order.
    pub weight: Vec<f32>,
}

/// The unit direction of grid point (`row`, `column`) of an `m x m` sphere: colatitude
/// `(row + 1/2) pi / m`, azimuth `(column + 1/2) 2 pi / m`.
pub fn grid_direction(row: usize, column: usize, m: usize) -> [f64; 3] {
    let rho = (column as f64 + 0.5) * 2.0 * PI / m as f64;
    let phi = (row as f64 + 0.5) * PI / m as f64;
    [rho.cos() * phi.sin(), rho.sin() * phi.sin(), phi.cos()]
}

impl ResampleTable {
    /// The table of viewpoint rotation `r` (row-major): grid point `k` moves to `r^T p_k`, and
    /// each grid point `u` reads its three nearest moved points (Euclidean distance, in f64; on
    /// equal distances the lower index wins, as the official kernel's strict comparisons do:
    /// [`three_nearest`]).
    pub fn new(r: &[[f64; 3]; 3], m: usize) -> Self {
        let grid: Vec<[f64; 3]> = (0..m * m)
            .map(|k| grid_direction(k / m, k % m, m))
            .collect();
        let moved: Vec<[f64; 3]> = grid
            .iter()
            .map(|p| std::array::from_fn(|i| (0..3).map(|j| r[j][i] * p[j]).sum()))
            .collect();
        let mut index = Vec::with_capacity(3 * m * m);
        let mut weight = Vec::with_capacity(3 * m * m);
        for (nearest, weights) in three_nearest(&grid, &moved) {
            index.extend(nearest);
            weight.extend(weights.map(|w| w as f32));
        }
        Self { index, weight }
    }

    /// The table of `bins` on an `m x m` sphere, computed once per process and shared.
    pub fn of_bins(bins: ViewpointBins, m: usize) -> Arc<ResampleTable> {
        type Cache = Mutex<HashMap<(usize, ViewpointBins), Arc<ResampleTable>>>;
        static CACHE: OnceLock<Cache> = OnceLock::new();
        let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
        let key = (m, bins);
        if let Some(table) = lock(cache).get(&key) {
            return table.clone();
        }
        let table = Arc::new(Self::new(&bins.rotation(m), m));
        lock(cache).insert(key, table.clone());
        table
    }
}

/// The cache holds finished tables only, so a panic elsewhere leaves nothing half-written.
fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Resamples features `[B, C, m, m]` by one table per instance: `out[b, :, u] = sum_i w_i
/// x[b, :, k_i]`. The indices and weights are constants; the gradient flows to `x`.
pub fn resample(x: Tensor<4>, tables: &[Arc<ResampleTable>]) -> Tensor<4> {
    let [b, c, rows, cols] = x.dims();
    let cells = rows * cols;
    let device = x.device();
    let mut index = Vec::with_capacity(b * 3 * cells);
    let mut weight = Vec::with_capacity(b * 3 * cells);
    for (i, table) in tables.iter().enumerate() {
        index.extend(table.index.iter().map(|&k| (i * cells + k) as i64));
        weight.extend_from_slice(&table.weight);
    }
    let index = Tensor::<1, Int>::from_data(TensorData::new(index, [b * 3 * cells]), &device);
    let weight = Tensor::<4>::from_data(TensorData::new(weight, [b, cells, 3, 1]), &device);
    let rows_of = x.permute([0, 2, 3, 1]).reshape([b * cells, c]);
    let picked = rows_of.select(0, index).reshape([b, cells, 3, c]);
    (picked * weight)
        .sum_dim(2)
        .reshape([b, rows, cols, c])
        .permute([0, 3, 1, 2])
}

/// The rotation matrix of a 6D representation (official `Ortho6d2Mat`): `y = normalise(b)`,
/// `z = normalise(a x y)`, `x = y x z`, columns `(x, y, z)`. `[B, 6]` -> `[B, 3, 3]`.
pub fn ortho6d_to_matrix(r6d: Tensor<2>) -> Tensor<3> {
    let normalise = |v: Tensor<2>| {
        let norm = v.clone().powi_scalar(2).sum_dim(1).sqrt().clamp_min(1e-8);
        v / norm
    };
    let a = r6d.clone().narrow(1, 0, 3);
    let y = normalise(r6d.narrow(1, 3, 3));
    let z = normalise(a.cross(y.clone(), 1));
    let x = y.clone().cross(z.clone(), 1);
    Tensor::stack(vec![x, y, z], 2)
}

/// The official `I_Branch` (one class).
#[derive(Module, Debug)]
pub struct InPlaneBranch {
    /// Zero-padded convolutions: one 3x3 of stride 1, three 3x3 of stride 2, then one whose
    /// kernel covers the remaining `m / 8` grid.
    pub convs: Vec<Conv2d>,
    /// Their normalisations.
    pub conv_norms: Vec<Norm>,
    /// Hidden linear layers (no bias).
    pub hidden: Vec<Linear>,
    /// Their normalisations.
    pub hidden_norms: Vec<Norm>,
    /// The 6D output (with bias).
    pub output: Linear,
}

impl InPlaneBranch {
    /// The branch on `c_in`-channel features of an `m x m` sphere: the five convolution widths
    /// `convs` and the hidden widths `hidden`.
    pub fn new(c_in: usize, m: usize, convs: &[usize], hidden: &[usize], device: &Device) -> Self {
        let mut width = c_in;
        let mut layers = Vec::with_capacity(convs.len());
        let mut norms = Vec::with_capacity(convs.len());
        let last = convs.len().saturating_sub(1);
        for (i, &c) in convs.iter().enumerate() {
            let conv = match i {
                0 => padded_conv2d(width, c, 3, 1, 1, device),
                i if i == last => padded_conv2d(width, c, (m / 8).max(1), 1, 0, device),
                _ => padded_conv2d(width, c, 3, 2, 1, device),
            };
            layers.push(conv);
            norms.push(Norm::new(c, device));
            width = c;
        }
        let mut linears = Vec::with_capacity(hidden.len());
        let mut hidden_norms = Vec::with_capacity(hidden.len());
        for &h in hidden {
            linears.push(LinearConfig::new(width, h).with_bias(false).init(device));
            hidden_norms.push(Norm::new(h, device));
            width = h;
        }
        Self {
            convs: layers,
            conv_norms: norms,
            hidden: linears,
            hidden_norms,
            output: LinearConfig::new(width, 6).init(device),
        }
    }

    /// Features `[B, C, m, m]` and each instance's viewpoint bins -> the in-plane rotation
    /// `[B, 3, 3]` (the rotation in the viewpoint's frame).
    pub fn forward(&self, x: Tensor<4>, bins: &[ViewpointBins]) -> Tensor<3> {
        let [_, _, m, _] = x.dims();
        let tables: Vec<_> = bins.iter().map(|&b| ResampleTable::of_bins(b, m)).collect();
        let mut x = resample(x, &tables);
        for (conv, norm) in self.convs.iter().zip(&self.conv_norms) {
            x = relu(norm.forward(conv.forward(x)));
        }
        let [b, c, h, w] = x.dims();
        let mut v = x.reshape([b, c * h * w]);
        for (linear, norm) in self.hidden.iter().zip(&self.hidden_norms) {
            v = relu(norm.forward(linear.forward(v)));
        }
        ortho6d_to_matrix(self.output.forward(v))
    }
}
