//! Weighted average pooling (WAP): the area-weighted 2x2 pooling of DualPoseNet.

use burn::prelude::*;

use crate::SphereError;
use crate::tables;
use crate::transform::constant;

/// Area-weighted 2x2 pooling from an `n x n` grid to `n/2 x n/2`:
/// `y[I, J] = mean_{2x2} (x[i, j] s_j) / s'_J`, with `s_j = sin((2j+1) pi / 2n)` and `s'` the same
/// formula on the coarse grid. Like the official code it maps a constant 1 to `cos(pi / 2n)`.
#[derive(Module, Debug)]
pub struct WeightedAveragePool {
    n: usize,
    /// `s_j`, `[1, n, 1]`.
    fine: Tensor<3>,
    /// `1 / (4 s'_J)`, `[1, n/2, 1]`.
    coarse: Tensor<3>,
}

impl WeightedAveragePool {
    /// Pooling for input grid `n` (even, at least 4).
    pub fn new(n: usize, device: &Device) -> Result<Self, SphereError> {
        tables::check_grid(n)?;
        Ok(Self {
            n,
            fine: constant(&tables::pooling_fine_weights(n), [1, n, 1], device),
            coarse: constant(&tables::pooling_coarse_factors(n), [1, n / 2, 1], device),
        })
    }

    /// Input grid size.
    pub fn grid(&self) -> usize {
        self.n
    }

    /// `[n, n, B, C]` -> `[n/2, n/2, B, C]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [n_lon, n_colat, batch, channels] = x.dims();
        let (h_lon, h_colat) = (n_lon / 2, n_colat / 2);
        let weighted = x.reshape([n_lon, n_colat, batch * channels]) * self.fine.clone(); // [n, n, BC]
        let lon_sum = weighted
            .reshape([h_lon, 2, n_colat * batch * channels])
            .sum_dim(1) // [n/2, 1, n*BC]
            .reshape([h_lon * h_colat, 2, batch * channels])
            .sum_dim(1) // [n/2 * n/2, 1, BC]
            .reshape([h_lon, h_colat, batch * channels]);
        (lon_sum * self.coarse.clone()).reshape([h_lon, h_colat, batch, channels])
    }
}
