//! Conversions between the loaders' batch-major layout and the layers' grid-major layout.

use burn::prelude::*;

/// `[B, n_lon, n_colat, C]` -> `[n_lon, n_colat, B, C]` (one copy, at the network input).
pub fn from_batch_major(x: Tensor<4>) -> Tensor<4> {
    x.permute([1, 2, 0, 3])
}

/// `[n_lon, n_colat, B, C]` -> `[B, n_lon, n_colat, C]` (the official flatten order per sample).
pub fn to_batch_major(x: Tensor<4>) -> Tensor<4> {
    x.permute([2, 0, 1, 3])
}
