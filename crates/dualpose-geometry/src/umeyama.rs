//! Umeyama similarity alignment and the RANSAC variant of the NOCS/DualPoseNet tool chain.

use nalgebra::{Matrix3, Vector3};
use rand::Rng;

use crate::GeometryError;
use crate::similarity::Similarity;

/// Least-squares similarity `T ~ s R S + t` between corresponding point sets (Umeyama 1991),
/// with the reflection fix: when `det(U) det(V^T) < 0` the smallest singular value and its
/// column of `U` are negated, so `R` is always a proper rotation.
pub fn umeyama(
    source: &[Vector3<f64>],
    target: &[Vector3<f64>],
) -> Result<Similarity, GeometryError> {
    check_correspondences(source, target, 3)?;
    let n = source.len() as f64;
    let mean_s = source.iter().sum::<Vector3<f64>>() / n;
    let mean_t = target.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (s, t) in source.iter().zip(target) {
        let (sc, tc) = (s - mean_s, t - mean_t);
        cov += tc * sc.transpose();
        var_s += sc.norm_squared();
    }
    cov /= n;
    var_s /= n;
    if var_s <= f64::MIN_POSITIVE {
        return Err(GeometryError::Degenerate);
    }
    let svd = cov.svd(true, true);
    let (Some(mut u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(GeometryError::Degenerate);
    };
    let mut d = svd.singular_values;
    if u.determinant() * v_t.determinant() < 0.0 {
        let smallest = d.imin();
        d[smallest] = -d[smallest];
        let column = -u.column(smallest);
        u.set_column(smallest, &column);
    }
    let rotation = u * v_t;
    let scale = d.sum() / var_s;
    if scale <= 0.0 || !scale.is_finite() {
        return Err(GeometryError::Degenerate);
    }
    let translation = mean_t - scale * (rotation * mean_s);
    Ok(Similarity {
        scale,
        rotation,
        translation,
    })
}

/// Equal lengths, at least `needed` points, all coordinates finite.
fn check_correspondences(
    source: &[Vector3<f64>],
    target: &[Vector3<f64>],
    needed: usize,
) -> Result<(), GeometryError> {
    if source.len() != target.len() {
        return Err(GeometryError::LengthMismatch {
            source_len: source.len(),
            target_len: target.len(),
        });
    }
    if source.len() < needed {
        return Err(GeometryError::TooFewPoints {
            needed,
            got: source.len(),
        });
    }
    if source
        .iter()
        .chain(target)
        .any(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(GeometryError::NonFinite {
            what: "alignment points",
        });
    }
    Ok(())
}

/// Parameters of [`ransac_umeyama`]; the defaults are the official ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacConfig {
    /// Maximum number of hypotheses.
    pub max_iterations: usize,
    /// Points per hypothesis (drawn with replacement).
    pub sample_size: usize,
    /// Inlier threshold as a fraction of the source diameter.
    pub threshold_fraction: f64,
    /// Early-stop confidence.
    pub confidence: f64,
    /// The best inlier ratio below which there is no alignment.
    pub min_inlier_ratio: f64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            max_iterations: 128,
            sample_size: 5,
            threshold_fraction: 0.1,
            confidence: 0.99,
            min_inlier_ratio: 0.1,
        }
    }
}

/// A successful RANSAC alignment.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacAlignment {
    /// Umeyama on the best hypothesis' inliers.
    pub similarity: Similarity,
    /// Inlier ratio of the best hypothesis.
    pub inlier_ratio: f64,
    /// Indices of the best hypothesis' inliers.
    pub inliers: Vec<usize>,
    /// Hypotheses evaluated before stopping.
    pub hypotheses: usize,
}

/// Why RANSAC produced no alignment.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlignmentFailure {
    /// Bad input (lengths, too few points, non-finite values, zero spread).
    #[error(transparent)]
    Input(#[from] GeometryError),
    /// No hypothesis reached the minimum inlier ratio.
    #[error("no alignment: best inlier ratio {best_ratio:.3} is below {min_ratio}")]
    NoAlignment {
        /// The best inlier ratio found.
        best_ratio: f64,
        /// The required minimum.
        min_ratio: f64,
    },
}

/// RANSAC-Umeyama as the official target derivation: hypotheses from `sample_size` random
/// indices, inliers are points whose residual is strictly below `s_hyp * diameter * fraction`
/// (the diameter is twice the largest distance of a source point from the source centroid), the
/// hypothesis with the strictly highest inlier ratio wins, the loop stops after iteration `i`
/// (0-based) once `1 - (1 - ratio^k)^i > confidence`, and the result is Umeyama on the winner's
/// inliers. Below `min_inlier_ratio` there is no alignment ([`AlignmentFailure::NoAlignment`]).
pub fn ransac_umeyama<R: Rng + ?Sized>(
    source: &[Vector3<f64>],
    target: &[Vector3<f64>],
    config: &RansacConfig,
    rng: &mut R,
) -> Result<RansacAlignment, AlignmentFailure> {
    check_correspondences(source, target, config.sample_size.max(3))?;
    let n = source.len();
    let centroid = source.iter().sum::<Vector3<f64>>() / n as f64;
    let diameter = 2.0
        * source
            .iter()
            .map(|p| (p - centroid).norm())
            .fold(0.0, f64::max);
    let threshold = diameter * config.threshold_fraction;

    let mut best_ratio = 0.0;
    let mut best_inliers: Vec<usize> = Vec::new();
    let mut hypotheses = 0;
    let mut sample_s = Vec::with_capacity(config.sample_size);
    let mut sample_t = Vec::with_capacity(config.sample_size);
    for iteration in 0..config.max_iterations {
        hypotheses += 1;
        sample_s.clear();
        sample_t.clear();
        for _ in 0..config.sample_size {
            let index = rng.random_range(0..n);
            sample_s.push(source[index]);
            sample_t.push(target[index]);
        }
        if let Ok(hypothesis) = umeyama(&sample_s, &sample_t) {
            let limit = hypothesis.scale * threshold;
            let inliers: Vec<usize> = (0..n)
                .filter(|&i| (hypothesis.apply(&source[i]) - target[i]).norm() < limit)
                .collect();
            let ratio = inliers.len() as f64 / n as f64;
            if ratio > best_ratio {
                best_ratio = ratio;
                best_inliers = inliers;
            }
        }
        let reached =
            1.0 - (1.0 - best_ratio.powi(config.sample_size as i32)).powi(iteration as i32);
        if reached > config.confidence {
            break;
        }
    }
    if best_ratio < config.min_inlier_ratio || best_inliers.len() < 3 {
        return Err(AlignmentFailure::NoAlignment {
            best_ratio,
            min_ratio: config.min_inlier_ratio,
        });
    }
    let inlier_s: Vec<_> = best_inliers.iter().map(|&i| source[i]).collect();
    let inlier_t: Vec<_> = best_inliers.iter().map(|&i| target[i]).collect();
    let similarity = umeyama(&inlier_s, &inlier_t)?;
    Ok(RansacAlignment {
        similarity,
        inlier_ratio: best_ratio,
        inliers: best_inliers,
        hypotheses,
    })
}
