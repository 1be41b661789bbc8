//! Host-side (f64) tables for the Driscoll-Healy grid: quadrature weights, normalised associated
//! Legendre functions, real spherical harmonics, the dense and separated transform matrices, the
//! anchor interpolation matrix and the pooling weights.
//!
//! Everything here is plain Rust without Burn, computed in f64 and later uploaded as f32 constant
//! tensors by [`crate::transform`]. Matrices are row-major `Vec<f64>` with their shape documented
//! on each function.
//!
//! Conventions (see `docs/sphere.md`):
//! - grid `n x n`, colatitude `theta_j = pi j / n`, longitude `phi_i = 2 pi i / n`, array layout
//!   `[lon, colat]`, pixel index `p = i * n + j`;
//! - bandwidth `L = n / 2`, degrees `l = 0 .. L-1`;
//! - real orthonormal harmonics without the Condon-Shortley phase, flat index `k = l^2 + l + m`.

use std::f64::consts::PI;

use crate::SphereError;

/// Checks that `n` is a valid Driscoll-Healy grid size for a spherical layer: even and at least 4,
/// so that the bandwidth `n / 2` is at least 2.
pub fn check_grid(n: usize) -> Result<(), SphereError> {
    if n < 4 || !n.is_multiple_of(2) {
        return Err(SphereError::InvalidGrid(n));
    }
    Ok(())
}

/// Colatitudes `theta_j = pi j / n`, `j = 0 .. n-1` (north pole included, south pole excluded).
pub fn colatitudes(n: usize) -> Vec<f64> {
    (0..n).map(|j| PI * j as f64 / n as f64).collect()
}

/// Longitudes `phi_i = 2 pi i / n`, `i = 0 .. n-1`.
pub fn longitudes(n: usize) -> Vec<f64> {
    (0..n).map(|i| 2.0 * PI * i as f64 / n as f64).collect()
}

/// Driscoll-Healy colatitude weights
/// `w_j = (2/B) sin(theta_j) sum_{l<B} sin((2l+1) theta_j) / (2l+1)` with `B = n/2`.
///
/// They sum to 2 (the integral of `sin(theta)` over `[0, pi]`) and `w_0 = 0`.
pub fn quadrature_weights(n: usize) -> Vec<f64> {
    let b = n / 2;
    colatitudes(n)
        .into_iter()
        .map(|theta| {
            let sum: f64 = (0..b)
                .map(|l| {
                    let k = (2 * l + 1) as f64;
                    (k * theta).sin() / k
                })
                .sum();
            2.0 / b as f64 * theta.sin() * sum
        })
        .collect()
}

/// Per-pixel quadrature weights `q_j = w_j * 2 pi / n`: `sum_{i,j} q_j f(theta_j, phi_i)`
/// integrates `f` over the sphere.
pub fn pixel_weights(n: usize) -> Vec<f64> {
    let scale = 2.0 * PI / n as f64;
    quadrature_weights(n)
        .into_iter()
        .map(|w| w * scale)
        .collect()
}

/// Number of coefficients of bandwidth `l_max` (degrees `0 .. l_max-1`): `l_max^2`.
pub fn coefficient_count(bandwidth: usize) -> usize {
    bandwidth * bandwidth
}

/// Flat coefficient index `k = l^2 + l + m` for degree `l` and order `m` in `-l ..= l`.
pub fn coefficient_index(l: usize, m: i64) -> usize {
    debug_assert!(m.unsigned_abs() as usize <= l);
    ((l * l + l) as i64 + m) as usize
}

/// Inverse of [`coefficient_index`]: `(l, m)` of flat index `k`.
pub fn degree_order(k: usize) -> (usize, i64) {
    let l = (k as f64).sqrt() as usize;
    // Guard against floating-point rounding of the square root.
    let l = if (l + 1) * (l + 1) <= k {
        l + 1
    } else if l * l > k {
        l - 1
    } else {
        l
    };
    (l, k as i64 - (l * l + l) as i64)
}

/// Normalised associated Legendre functions `Pbar_l^m(x)` for `0 <= m <= l < bandwidth`, with the
/// `1/sqrt(4 pi)` factor included (so that `2 pi int Pbar^2 sin = 1`), by the stable recurrence.
#[derive(Debug, Clone)]
pub struct LegendreTable {
    bandwidth: usize,
    values: Vec<f64>,
}

impl LegendreTable {
    /// Evaluates every `Pbar_l^m(cos theta)` with `l < bandwidth` at colatitude `theta`.
    pub fn at_colatitude(bandwidth: usize, theta: f64) -> Self {
        Self::new(bandwidth, theta.cos(), theta.sin())
    }

    /// Evaluates at `x = cos(theta)` with `s = sin(theta) >= 0` given explicitly (exact at the poles).
    pub fn new(bandwidth: usize, x: f64, s: f64) -> Self {
        let mut values = vec![0.0; bandwidth * (bandwidth + 1) / 2];
        let idx = |l: usize, m: usize| l * (l + 1) / 2 + m;
        let mut diagonal = 1.0 / (4.0 * PI).sqrt();
        for m in 0..bandwidth {
            if m > 0 {
                diagonal *= ((2 * m + 1) as f64 / (2 * m) as f64).sqrt() * s;
            }
            values[idx(m, m)] = diagonal;
            if m + 1 < bandwidth {
                values[idx(m + 1, m)] = ((2 * m + 3) as f64).sqrt() * x * diagonal;
            }
            for l in (m + 2)..bandwidth {
                let (lf, mf) = (l as f64, m as f64);
                let a = ((4.0 * lf * lf - 1.0) / (lf * lf - mf * mf)).sqrt();
                let b = (((lf - 1.0) * (lf - 1.0) - mf * mf)
                    / (4.0 * (lf - 1.0) * (lf - 1.0) - 1.0))
                    .sqrt();
                values[idx(l, m)] = a * (x * values[idx(l - 1, m)] - b * values[idx(l - 2, m)]);
            }
        }
        Self { bandwidth, values }
    }

    /// `Pbar_l^m`, for `m <= l < bandwidth`.
    pub fn get(&self, l: usize, m: usize) -> f64 {
        debug_assert!(m <= l && l < self.bandwidth);
        self.values[l * (l + 1) / 2 + m]
    }
}

/// Factor `N_m` of the real harmonics: 1 for `m = 0`, `sqrt(2)` otherwise.
fn order_norm(m: i64) -> f64 {
    if m == 0 { 1.0 } else { 2f64.sqrt() }
}

/// Longitude factor of the real harmonic of order `m`: `cos(m phi)`, 1, or `sin(|m| phi)`.
fn order_trig(m: i64, phi: f64) -> f64 {
    match m {
        0 => 1.0,
        m if m > 0 => (m as f64 * phi).cos(),
        m => ((-m) as f64 * phi).sin(),
    }
}

/// Every real orthonormal harmonic `Y_k(theta, phi)`, `k < bandwidth^2`, at one point.
pub fn real_harmonics(bandwidth: usize, theta: f64, phi: f64) -> Vec<f64> {
    let legendre = LegendreTable::at_colatitude(bandwidth, theta);
    let mut out = vec![0.0; coefficient_count(bandwidth)];
    for l in 0..bandwidth {
        for m in -(l as i64)..=(l as i64) {
            out[coefficient_index(l, m)] =
                order_norm(m) * legendre.get(l, m.unsigned_abs() as usize) * order_trig(m, phi);
        }
    }
    out
}

/// Real harmonics at a unit vector `(x, y, z)` (z is the polar axis, `phi = atan2(y, x)`).
pub fn real_harmonics_at(bandwidth: usize, point: [f64; 3]) -> Vec<f64> {
    let [x, y, z] = point;
    let norm = (x * x + y * y + z * z).sqrt();
    let theta = (z / norm).clamp(-1.0, 1.0).acos();
    let phi = y.atan2(x);
    real_harmonics(bandwidth, theta, phi)
}

/// Unit vector of grid pixel `(i, j)` = (longitude index, colatitude index).
pub fn grid_point(n: usize, i: usize, j: usize) -> [f64; 3] {
    let theta = PI * j as f64 / n as f64;
    let phi = 2.0 * PI * i as f64 / n as f64;
    [
        theta.sin() * phi.cos(),
        theta.sin() * phi.sin(),
        theta.cos(),
    ]
}

/// Dense transform tables of an `n x n` grid (`L = n/2`, `P = n^2` pixels, `K = L^2` coefficients).
#[derive(Debug, Clone)]
pub struct DenseTables {
    /// Grid size `n`.
    pub n: usize,
    /// Analysis matrix transposed, `[K, P]`: `A^T[k, p] = q_j Y_k(theta_j, phi_i)`.
    pub analysis_t: Vec<f64>,
    /// Synthesis matrix transposed, `[P, K]`: `S^T[p, k] = Y_k(theta_j, phi_i)`.
    pub synthesis_t: Vec<f64>,
}

impl DenseTables {
    /// Builds the dense tables; `n` must satisfy [`check_grid`].
    pub fn new(n: usize) -> Result<Self, SphereError> {
        check_grid(n)?;
        let bandwidth = n / 2;
        let k_count = coefficient_count(bandwidth);
        let p_count = n * n;
        let weights = pixel_weights(n);
        let thetas = colatitudes(n);
        let phis = longitudes(n);
        let mut analysis_t = vec![0.0; k_count * p_count];
        let mut synthesis_t = vec![0.0; p_count * k_count];
        for (i, &phi) in phis.iter().enumerate() {
            for (j, &theta) in thetas.iter().enumerate() {
                let p = i * n + j;
                let y = real_harmonics(bandwidth, theta, phi);
                for (k, &value) in y.iter().enumerate() {
                    analysis_t[k * p_count + p] = weights[j] * value;
                    synthesis_t[p * k_count + k] = value;
                }
            }
        }
        Ok(Self {
            n,
            analysis_t,
            synthesis_t,
        })
    }

    /// Bandwidth `L = n / 2`.
    pub fn bandwidth(&self) -> usize {
        self.n / 2
    }

    /// Analysis of one map `[n * n]` (layout `[lon, colat]`) into `L^2` coefficients.
    pub fn analyse(&self, map: &[f64]) -> Vec<f64> {
        matvec(&self.analysis_t, map)
    }

    /// Synthesis of `L^2` coefficients onto the grid, `[n * n]` in `[lon, colat]` layout.
    pub fn synthesise(&self, coefficients: &[f64]) -> Vec<f64> {
        matvec(&self.synthesis_t, coefficients)
    }
}

fn matvec(matrix: &[f64], vector: &[f64]) -> Vec<f64> {
    matrix
        .chunks_exact(vector.len())
        .map(|row| row.iter().zip(vector).map(|(a, b)| a * b).sum())
        .collect()
}

/// Order `m` (signed: positive for cosine, negative for sine) of separated longitude mode `r`:
/// `r = 0` is `m = 0`, `r = 2m - 1` is `cos(m phi)`, `r = 2m` is `sin(m phi)`.
pub fn mode_order(r: usize) -> i64 {
    if r == 0 {
        0
    } else if r % 2 == 1 {
        r.div_ceil(2) as i64
    } else {
        -((r / 2) as i64)
    }
}

/// Separated transform tables of an `n x n` grid (`L = n/2`, `R = 2L - 1` longitude modes).
///
/// Coefficients live in a padded `[R, L]` array whose entry `(r, l)` is the coefficient of degree
/// `l` and order [`mode_order`]`(r)`; entries with `l < |m|` are exact zeros.
#[derive(Debug, Clone)]
pub struct SeparatedTables {
    /// Grid size `n`.
    pub n: usize,
    /// Longitude modes `[n, R]`: `D[i, r] = cos(m phi_i)`, `sin(|m| phi_i)` or 1.
    pub dft: Vec<f64>,
    /// Transposed longitude modes `[R, n]`.
    pub dft_t: Vec<f64>,
    /// Analysis Legendre matrices `[R, L, n]`: `q_j N_m Pbar_l^|m|(cos theta_j)`, zero for `l < |m|`.
    pub legendre_analysis: Vec<f64>,
    /// Synthesis Legendre matrices `[R, n, L]`: `N_m Pbar_l^|m|(cos theta_j)`, zero for `l < |m|`.
    pub legendre_synthesis: Vec<f64>,
}

impl SeparatedTables {
    /// Builds the separated tables; `n` must satisfy [`check_grid`].
    pub fn new(n: usize) -> Result<Self, SphereError> {
        check_grid(n)?;
        let bandwidth = n / 2;
        let modes = 2 * bandwidth - 1;
        let phis = longitudes(n);
        let thetas = colatitudes(n);
        let weights = pixel_weights(n);
        let mut dft = vec![0.0; n * modes];
        let mut dft_t = vec![0.0; modes * n];
        for (i, &phi) in phis.iter().enumerate() {
            for r in 0..modes {
                let value = order_trig(mode_order(r), phi);
                dft[i * modes + r] = value;
                dft_t[r * n + i] = value;
            }
        }
        let mut legendre_analysis = vec![0.0; modes * bandwidth * n];
        let mut legendre_synthesis = vec![0.0; modes * n * bandwidth];
        for (j, &theta) in thetas.iter().enumerate() {
            let legendre = LegendreTable::at_colatitude(bandwidth, theta);
            for r in 0..modes {
                let m = mode_order(r);
                let m_abs = m.unsigned_abs() as usize;
                for l in m_abs..bandwidth {
                    let value = order_norm(m) * legendre.get(l, m_abs);
                    legendre_analysis[(r * bandwidth + l) * n + j] = weights[j] * value;
                    legendre_synthesis[(r * n + j) * bandwidth + l] = value;
                }
            }
        }
        Ok(Self {
            n,
            dft,
            dft_t,
            legendre_analysis,
            legendre_synthesis,
        })
    }

    /// Bandwidth `L = n / 2`.
    pub fn bandwidth(&self) -> usize {
        self.n / 2
    }

    /// Number of longitude modes `R = 2L - 1`.
    pub fn modes(&self) -> usize {
        2 * self.bandwidth() - 1
    }

    /// Analysis of one map `[n * n]` (`[lon, colat]`) into the padded `[R, L]` coefficient array.
    pub fn analyse(&self, map: &[f64]) -> Vec<f64> {
        let (n, l_count, modes) = (self.n, self.bandwidth(), self.modes());
        // Longitude step: y1[r, j] = sum_i D[i, r] map[i, j].
        let mut y1 = vec![0.0; modes * n];
        for r in 0..modes {
            for i in 0..n {
                let d = self.dft_t[r * n + i];
                for j in 0..n {
                    y1[r * n + j] += d * map[i * n + j];
                }
            }
        }
        let mut out = vec![0.0; modes * l_count];
        for r in 0..modes {
            for l in 0..l_count {
                let row = &self.legendre_analysis[(r * l_count + l) * n..(r * l_count + l + 1) * n];
                out[r * l_count + l] = row
                    .iter()
                    .zip(&y1[r * n..(r + 1) * n])
                    .map(|(a, b)| a * b)
                    .sum();
            }
        }
        out
    }

    /// Synthesis of a padded `[R, L]` coefficient array onto the grid, `[n * n]` in `[lon, colat]`.
    pub fn synthesise(&self, padded: &[f64]) -> Vec<f64> {
        let (n, l_count, modes) = (self.n, self.bandwidth(), self.modes());
        let mut z = vec![0.0; modes * n];
        for r in 0..modes {
            for j in 0..n {
                let row =
                    &self.legendre_synthesis[(r * n + j) * l_count..(r * n + j + 1) * l_count];
                z[r * n + j] = row
                    .iter()
                    .zip(&padded[r * l_count..(r + 1) * l_count])
                    .map(|(a, b)| a * b)
                    .sum();
            }
        }
        let mut map = vec![0.0; n * n];
        for i in 0..n {
            for r in 0..modes {
                let d = self.dft[i * modes + r];
                for j in 0..n {
                    map[i * n + j] += d * z[r * n + j];
                }
            }
        }
        map
    }

    /// For each flat index `k < L^2`, the position `r * L + l` of that coefficient in the padded
    /// `[R, L]` layout.
    pub fn flat_to_padded(&self) -> Vec<usize> {
        let l_count = self.bandwidth();
        (0..coefficient_count(l_count))
            .map(|k| {
                let (l, m) = degree_order(k);
                let r = match m {
                    0 => 0,
                    m if m > 0 => 2 * m as usize - 1,
                    m => 2 * m.unsigned_abs() as usize,
                };
                r * l_count + l
            })
            .collect()
    }
}

/// Anchor interpolation matrix `M[K, L]` (row-major): `M[kappa, l] = max(0, 1 - |x_l - a_kappa| (K-1))`
/// with anchors `a_kappa = kappa / (K-1)` and degrees `x_l = l / (L-1)`.
///
/// Requires `2 <= anchors <= bandwidth`; it is the identity when `anchors == bandwidth`.
pub fn anchor_interpolation(anchors: usize, bandwidth: usize) -> Result<Vec<f64>, SphereError> {
    if anchors < 2 || anchors > bandwidth {
        return Err(SphereError::InvalidAnchors { anchors, bandwidth });
    }
    // |x_l - a_kappa| (K-1) = |l (K-1) - kappa (L-1)| / (L-1), evaluated in integers so that
    // anchors that coincide with degrees get weights of exactly 1 and 0.
    let mut matrix = vec![0.0; anchors * bandwidth];
    for kappa in 0..anchors {
        for l in 0..bandwidth {
            let distance = (l * (anchors - 1)).abs_diff(kappa * (bandwidth - 1));
            matrix[kappa * bandwidth + l] =
                (1.0 - distance as f64 / (bandwidth - 1) as f64).max(0.0);
        }
    }
    Ok(matrix)
}

/// Funk-Hecke factor of the zonal convolution, `2 pi sqrt(4 pi / (2l + 1))`, for `l < bandwidth`.
pub fn degree_factors(bandwidth: usize) -> Vec<f64> {
    (0..bandwidth)
        .map(|l| 2.0 * PI * (4.0 * PI / (2 * l + 1) as f64).sqrt())
        .collect()
}

/// Effective number of anchors of a layer: `min(anchors, bandwidth)`.
pub fn effective_anchors(anchors: usize, bandwidth: usize) -> usize {
    anchors.min(bandwidth)
}

/// Standard deviation of the truncated-normal anchor initialisation,
/// `2 / (2 pi sqrt(L C_in))` with `L = n / 2` of the layer's input grid.
pub fn init_std(grid: usize, channels_in: usize) -> f64 {
    2.0 / (2.0 * PI * ((grid / 2) as f64 * channels_in as f64).sqrt())
}

/// Fine-row weights of weighted average pooling on grid `n`: `s_j = sin((2j + 1) pi / (2n))`.
pub fn pooling_fine_weights(n: usize) -> Vec<f64> {
    (0..n)
        .map(|j| ((2 * j + 1) as f64 * PI / (2 * n) as f64).sin())
        .collect()
}

/// Coarse-row normalisation of weighted average pooling from grid `n` to `n/2`:
/// `1 / (4 s'_J)` with `s'_J = sin((2J + 1) pi / n)`, folding the mean over the 2x2 block.
pub fn pooling_coarse_factors(n: usize) -> Vec<f64> {
    pooling_fine_weights(n / 2)
        .into_iter()
        .map(|s| 1.0 / (4.0 * s))
        .collect()
}
