//! Spherical harmonic transforms on Burn tensors: the dense matmul transform and the separated
//! transform (longitude DFT as a matmul, then one Legendre matmul per order), behind one interface.
//!
//! Maps are grid-major and channels-last, `[n_lon, n_colat, B, C]`, so that every step is a plain or
//! batched matmul on contiguous views. A *spectrum* is a rank-4 tensor whose layout depends on the
//! transform:
//! - dense: `[1, L^2, B, C]` (flat index `k = l^2 + l + m`);
//! - separated: `[R, L, B, C]`, padded, `R = 2L - 1` (see [`tables::SeparatedTables`]).
//!
//! Use [`SphereTransform::to_flat`] to obtain the canonical `[L^2, B, C]` coefficients from either.
//! The tables are constant tensors (not parameters): they are not trained and not saved.

use std::fmt;
use std::str::FromStr;

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::SphereError;
use crate::tables::{self, DenseTables, SeparatedTables};

/// Which transform a layer uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransformKind {
    /// One dense matmul per direction (`n^2 x L^2` tables).
    Dense,
    /// Longitude DFT matmul followed by per-order Legendre matmuls.
    Separated,
    /// The measured-fastest choice for the grid size ([`TransformKind::resolve`]).
    Auto,
}

impl TransformKind {
    /// The concrete transform for grid `n`: `Auto` becomes [`TransformKind::Separated`] for
    /// `n >= 8` and [`TransformKind::Dense`] below, following `docs/benchmarks.md` (at the
    /// channel counts of the paper network the separated layer is the faster one from n = 8 up).
    pub fn resolve(self, n: usize) -> TransformKind {
        match self {
            TransformKind::Auto if n >= 8 => TransformKind::Separated,
            TransformKind::Auto => TransformKind::Dense,
            kind => kind,
        }
    }

    /// The name accepted by [`FromStr`].
    pub fn name(self) -> &'static str {
        match self {
            TransformKind::Dense => "dense",
            TransformKind::Separated => "separated",
            TransformKind::Auto => "auto",
        }
    }
}

impl fmt::Display for TransformKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TransformKind {
    type Err = SphereError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "dense" => Ok(TransformKind::Dense),
            "separated" => Ok(TransformKind::Separated),
            "auto" => Ok(TransformKind::Auto),
            other => Err(SphereError::UnknownTransform(other.to_string())),
        }
    }
}

/// Uploads a row-major f64 host matrix as an f32 constant tensor.
pub(crate) fn constant<const D: usize>(
    values: &[f64],
    shape: [usize; D],
    device: &Device,
) -> Tensor<D> {
    let data: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// Column blocks of [`longitude_product`].
const LONGITUDE_BLOCKS: usize = 8;

/// The narrowest `x` [`longitude_product`] splits into blocks.
const LONGITUDE_BLOCKED_MIN: usize = 8192;

/// `table [M, K] . x [K, N]`, the longitude step of the separated transform (M, K about 64, N
/// the grid's other axis times batch times channels). For wide `x` it runs as one batched matmul
/// over [`LONGITUDE_BLOCKS`] column blocks, `[1, M, K] . [blocks, K, N / blocks]`, and the blocks
/// are put back side by side: on Burn's CPU matmul that is 1.2-2.4 times faster than the one
/// wide product, the copy included (`docs/benchmarks.md`). The same values.
pub fn longitude_product(table: &Tensor<2>, x: Tensor<2>) -> Tensor<2> {
    let [m, k] = table.dims();
    let [_, n] = x.dims();
    if n < LONGITUDE_BLOCKED_MIN || !n.is_multiple_of(LONGITUDE_BLOCKS) {
        return table.clone().matmul(x);
    }
    let width = n / LONGITUDE_BLOCKS;
    let blocks = x.reshape([k, LONGITUDE_BLOCKS, width]).swap_dims(0, 1); // [blocks, K, width]
    table
        .clone()
        .unsqueeze::<3>()
        .matmul(blocks) // [blocks, M, width]
        .swap_dims(0, 1)
        .reshape([m, n])
}

/// Dense transform: `f_hat = A^T f`, `f = S^T f_hat`.
#[derive(Module, Debug)]
pub struct DenseTransform {
    n: usize,
    /// `[L^2, n^2]`.
    analysis_t: Tensor<2>,
    /// `[n^2, L^2]`.
    synthesis_t: Tensor<2>,
    /// Degree `l` of each flat coefficient, `[L^2]`.
    degree_of: Tensor<1, Int>,
}

impl DenseTransform {
    /// Builds the tables for grid `n` on `device`.
    pub fn new(n: usize, device: &Device) -> Result<Self, SphereError> {
        let host = DenseTables::new(n)?;
        let bandwidth = n / 2;
        let k_count = bandwidth * bandwidth;
        let degrees: Vec<i32> = (0..k_count)
            .map(|k| tables::degree_order(k).0 as i32)
            .collect();
        Ok(Self {
            n,
            analysis_t: constant(&host.analysis_t, [k_count, n * n], device),
            synthesis_t: constant(&host.synthesis_t, [n * n, k_count], device),
            degree_of: Tensor::from_data(TensorData::new(degrees, [k_count]), device),
        })
    }

    /// `[n, n, B, C]` -> `[1, L^2, B, C]`.
    pub fn analysis(&self, x: Tensor<4>) -> Tensor<4> {
        let [n_lon, n_colat, batch, channels] = x.dims();
        let k_count = self.analysis_t.dims()[0];
        let x = x.reshape([n_lon * n_colat, batch * channels]); // [n^2, B*C]
        self.analysis_t
            .clone()
            .matmul(x) // [L^2, B*C]
            .reshape([1, k_count, batch, channels])
    }

    /// `[1, L^2, B, C]` -> `[n, n, B, C]`.
    pub fn synthesis(&self, spectrum: Tensor<4>) -> Tensor<4> {
        let [_, k_count, batch, channels] = spectrum.dims();
        let coefficients = spectrum.reshape([k_count, batch * channels]); // [L^2, B*C]
        self.synthesis_t
            .clone()
            .matmul(coefficients) // [n^2, B*C]
            .reshape([self.n, self.n, batch, channels])
    }

    /// Per-degree channel mixing with `kernel [L, C_in, C_out]`: `[1, L^2, B, C_in] -> [1, L^2, B, C_out]`.
    pub fn mix(&self, spectrum: Tensor<4>, kernel: Tensor<3>) -> Tensor<4> {
        let per_coefficient = kernel.select(0, self.degree_of.clone()); // [L^2, C_in, C_out]
        spectrum.matmul(per_coefficient.unsqueeze::<4>()) // [1, L^2, B, C_out]
    }
}

/// Separated transform: longitude DFT matmul, then one Legendre matmul per longitude mode.
#[derive(Module, Debug)]
pub struct SeparatedTransform {
    n: usize,
    /// `[R, n]`.
    dft_t: Tensor<2>,
    /// `[n, R]`.
    dft: Tensor<2>,
    /// `[R, L, n]`.
    legendre_analysis: Tensor<3>,
    /// `[R, n, L]`.
    legendre_synthesis: Tensor<3>,
    /// Position in the flattened padded `[R * L]` layout of each flat coefficient, `[L^2]`.
    flat_to_padded: Tensor<1, Int>,
    /// For each padded position, the flat index it holds, or `L^2` (a zero row) when empty, `[R * L]`.
    padded_from_flat: Tensor<1, Int>,
}

impl SeparatedTransform {
    /// Builds the tables for grid `n` on `device`.
    pub fn new(n: usize, device: &Device) -> Result<Self, SphereError> {
        let host = SeparatedTables::new(n)?;
        let (bandwidth, modes) = (host.bandwidth(), host.modes());
        let flat_to_padded = host.flat_to_padded();
        let k_count = flat_to_padded.len();
        let mut padded_from_flat = vec![k_count as i32; modes * bandwidth];
        for (k, &position) in flat_to_padded.iter().enumerate() {
            padded_from_flat[position] = k as i32;
        }
        let flat_to_padded: Vec<i32> = flat_to_padded.iter().map(|&p| p as i32).collect();
        Ok(Self {
            n,
            dft_t: constant(&host.dft_t, [modes, n], device),
            dft: constant(&host.dft, [n, modes], device),
            legendre_analysis: constant(&host.legendre_analysis, [modes, bandwidth, n], device),
            legendre_synthesis: constant(&host.legendre_synthesis, [modes, n, bandwidth], device),
            flat_to_padded: Tensor::from_data(TensorData::new(flat_to_padded, [k_count]), device),
            padded_from_flat: Tensor::from_data(
                TensorData::new(padded_from_flat, [modes * bandwidth]),
                device,
            ),
        })
    }

    /// `[n, n, B, C]` -> `[R, L, B, C]`.
    pub fn analysis(&self, x: Tensor<4>) -> Tensor<4> {
        let [n_lon, n_colat, batch, channels] = x.dims();
        let [modes, bandwidth, _] = self.legendre_analysis.dims();
        let x = x.reshape([n_lon, n_colat * batch * channels]); // [n_lon, n_colat*B*C]
        let y1 = longitude_product(&self.dft_t, x) // [R, n_colat*B*C]
            .reshape([modes, n_colat, batch * channels]);
        self.legendre_analysis
            .clone()
            .matmul(y1) // [R, L, B*C]
            .reshape([modes, bandwidth, batch, channels])
    }

    /// `[R, L, B, C]` -> `[n, n, B, C]`.
    pub fn synthesis(&self, spectrum: Tensor<4>) -> Tensor<4> {
        let [modes, bandwidth, batch, channels] = spectrum.dims();
        let n = self.n;
        let z = self
            .legendre_synthesis
            .clone()
            .matmul(spectrum.reshape([modes, bandwidth, batch * channels])) // [R, n_colat, B*C]
            .reshape([modes, n * batch * channels]);
        longitude_product(&self.dft, z) // [n_lon, n_colat*B*C]
            .reshape([n, n, batch, channels])
    }

    /// Per-degree channel mixing with `kernel [L, C_in, C_out]`: `[R, L, B, C_in] -> [R, L, B, C_out]`.
    ///
    /// The coefficients are regrouped by degree (one copy of the spectrum) so that the mixing is
    /// `L` matmuls `[R*B, C_in] . [C_in, C_out]` rather than `R*L` tiny ones, and the kernel's
    /// gradient comes out of `L` matmuls without a sum over orders.
    pub fn mix(&self, spectrum: Tensor<4>, kernel: Tensor<3>) -> Tensor<4> {
        let [modes, bandwidth, batch, c_in] = spectrum.dims();
        let [_, _, c_out] = kernel.dims();
        spectrum
            .swap_dims(0, 1) // [L, R, B, C_in]
            .reshape([bandwidth, modes * batch, c_in])
            .matmul(kernel) // [L, R*B, C_out]
            .reshape([bandwidth, modes, batch, c_out])
            .swap_dims(0, 1) // [R, L, B, C_out]
    }
}

/// A spherical harmonic transform of one grid size: dense or separated.
// One value per layer: the size difference of the variants' tensor handles does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum SphereTransform {
    /// See [`DenseTransform`].
    Dense(DenseTransform),
    /// See [`SeparatedTransform`].
    Separated(SeparatedTransform),
}

impl SphereTransform {
    /// Builds the transform of `kind` (resolved for `n`) for an `n x n` grid on `device`.
    pub fn new(n: usize, kind: TransformKind, device: &Device) -> Result<Self, SphereError> {
        Ok(match kind.resolve(n) {
            TransformKind::Dense => Self::Dense(DenseTransform::new(n, device)?),
            _ => Self::Separated(SeparatedTransform::new(n, device)?),
        })
    }

    /// The concrete kind (never `Auto`).
    pub fn kind(&self) -> TransformKind {
        match self {
            Self::Dense(_) => TransformKind::Dense,
            Self::Separated(_) => TransformKind::Separated,
        }
    }

    /// Grid size `n`.
    pub fn grid(&self) -> usize {
        match self {
            Self::Dense(t) => t.n,
            Self::Separated(t) => t.n,
        }
    }

    /// Bandwidth `L = n / 2`.
    pub fn bandwidth(&self) -> usize {
        self.grid() / 2
    }

    /// Forward transform (analysis): `[n, n, B, C]` -> spectrum.
    pub fn analysis(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            Self::Dense(t) => t.analysis(x),
            Self::Separated(t) => t.analysis(x),
        }
    }

    /// Inverse transform (synthesis): spectrum -> `[n, n, B, C]`.
    pub fn synthesis(&self, spectrum: Tensor<4>) -> Tensor<4> {
        match self {
            Self::Dense(t) => t.synthesis(spectrum),
            Self::Separated(t) => t.synthesis(spectrum),
        }
    }

    /// Per-degree channel mixing: the same `[C_in, C_out]` matrix `kernel[l]` for every order of
    /// degree `l`. `kernel` is `[L, C_in, C_out]`.
    pub fn mix(&self, spectrum: Tensor<4>, kernel: Tensor<3>) -> Tensor<4> {
        match self {
            Self::Dense(t) => t.mix(spectrum, kernel),
            Self::Separated(t) => t.mix(spectrum, kernel),
        }
    }

    /// Canonical flat coefficients `[L^2, B, C]` (index `k = l^2 + l + m`) of a spectrum.
    pub fn to_flat(&self, spectrum: Tensor<4>) -> Tensor<3> {
        let [a, b, batch, channels] = spectrum.dims();
        match self {
            Self::Dense(_) => spectrum.reshape([b, batch, channels]),
            Self::Separated(t) => spectrum
                .reshape([a * b, batch, channels])
                .select(0, t.flat_to_padded.clone()),
        }
    }

    /// Spectrum in this transform's layout from canonical flat coefficients `[L^2, B, C]`.
    pub fn from_flat(&self, flat: Tensor<3>) -> Tensor<4> {
        let [k_count, batch, channels] = flat.dims();
        match self {
            Self::Dense(_) => flat.reshape([1, k_count, batch, channels]),
            Self::Separated(t) => {
                let bandwidth = self.bandwidth();
                let zero_row = Tensor::zeros([1, batch, channels], &flat.device());
                // [L^2 + 1, B, C]: the last row is the zero that padding positions select.
                let padded_with_zero = Tensor::cat(vec![flat, zero_row], 0);
                padded_with_zero
                    .select(0, t.padded_from_flat.clone())
                    .reshape([2 * bandwidth - 1, bandwidth, batch, channels])
            }
        }
    }
}
