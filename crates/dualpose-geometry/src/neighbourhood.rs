//! PointNet++'s neighbourhoods of a point cloud: farthest-point sampling, the ball query and the
//! three nearest neighbours with their inverse-distance weights, as the CUDA kernels of the
//! PyTorch PointNet++ libraries compute them (float32 squared distances), with their order rules
//! made deterministic. These are index computations on the input points only, so a network
//! computes them once per batch on the host and gathers by them on the device.

use nalgebra::RealField;

/// Farthest-point sampling of `count` points (the kernel `furthest_point_sampling`): the first
/// point, then repeatedly the point whose squared distance to the chosen ones is largest. On
/// equal distances the earlier point wins (the kernel keeps a strictly larger one per thread,
/// in an order its threads fix). Once every point is chosen, the first point repeats. Empty
/// input gives nothing.
///
/// The kernel of one of the two libraries skips points within `sqrt(1e-3)` of the origin; the
/// other (the one VI-Net's base code bundles) has that test commented out, and so has this.
pub fn farthest_points(points: &[[f32; 3]], count: usize) -> Vec<usize> {
    if points.is_empty() {
        return Vec::new();
    }
    let mut nearest = vec![1e10_f32; points.len()];
    let mut chosen = Vec::with_capacity(count);
    let mut last = 0;
    for _ in 0..count {
        chosen.push(last);
        let from = points[last];
        let (mut best, mut best_at) = (-1.0_f32, 0);
        for (k, p) in points.iter().enumerate() {
            let d = squared_distance(p, &from).min(nearest[k]);
            nearest[k] = d;
            if d > best {
                best = d;
                best_at = k;
            }
        }
        last = best_at;
    }
    chosen
}

/// The ball query (the kernel `ball_query`): for each centre, the first `samples` points (in
/// index order) whose squared distance is below `radius²`; a centre with fewer repeats its
/// first one to fill, and one with none gets point 0 (the kernel's zeroed output).
/// `centres.len() * samples` indices, centre-major.
pub fn ball_query(
    points: &[[f32; 3]],
    centres: &[[f32; 3]],
    radius: f32,
    samples: usize,
) -> Vec<usize> {
    let limit = radius * radius;
    let mut out = Vec::with_capacity(centres.len() * samples);
    for c in centres {
        let start = out.len();
        for (k, p) in points.iter().enumerate() {
            if out.len() - start == samples {
                break;
            }
            if squared_distance(p, c) < limit {
                out.push(k);
            }
        }
        let first = out.get(start).copied().unwrap_or(0);
        out.resize(start + samples, first);
    }
    out
}

/// For each unknown point, its three nearest known points (the kernel `three_nn`: a strictly
/// smaller squared distance displaces, so the earlier point wins ties) and the interpolation
/// weights of `three_interpolate` as the feature-propagation module makes them: `1 / (d + 1e-8)`
/// of the Euclidean distances, normalised to sum 1. With fewer than three known points the
/// missing neighbours are point 0 with weight 0, as the kernel's initial (infinite) distance
/// gives. In the points' precision: `f32` as the kernel, `f64` where a caller wants the exact
/// order (VI-Net's resampling tables).
pub fn three_nearest<T: RealField + Copy>(
    unknown: &[[T; 3]],
    known: &[[T; 3]],
) -> Vec<([usize; 3], [T; 3])> {
    // The kernel's initial `1e40` is infinite in float32.
    let infinite = T::from_subset(&f64::INFINITY);
    let offset = T::from_subset(&1e-8);
    unknown
        .iter()
        .map(|u| {
            let mut best = [(infinite, 0usize); 3];
            for (k, p) in known.iter().enumerate() {
                let d = squared_distance(p, u);
                if d < best[0].0 {
                    best = [(d, k), best[0], best[1]];
                } else if d < best[1].0 {
                    best = [best[0], (d, k), best[1]];
                } else if d < best[2].0 {
                    best[2] = (d, k);
                }
            }
            let recip = best.map(|(d, _)| T::one() / (d.sqrt() + offset));
            let total = recip[0] + recip[1] + recip[2];
            (best.map(|(_, k)| k), recip.map(|r| r / total))
        })
        .collect()
}

fn squared_distance<T: RealField + Copy>(a: &[T; 3], b: &[T; 3]) -> T {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize) -> Vec<[f32; 3]> {
        (0..n).map(|i| [i as f32, 0.0, 0.0]).collect()
    }

    #[test]
    fn farthest_points_spread_out() {
        // 0, then the far end, then the middle.
        assert_eq!(farthest_points(&line(5), 3), vec![0, 4, 2]);
        // Ties go to the earlier point: 1 and 3 are both at distance 1 after {0, 4, 2}.
        assert_eq!(farthest_points(&line(5), 4), vec![0, 4, 2, 1]);
        // Past the last point the first repeats.
        assert_eq!(farthest_points(&line(2), 4), vec![0, 1, 0, 0]);
        assert!(farthest_points(&[], 3).is_empty());
    }

    #[test]
    fn ball_query_takes_the_first_inside_and_fills() {
        let points = line(6);
        // Radius 1.5 about 2: points 1, 2, 3 in index order.
        let got = ball_query(&points, &[[2.0, 0.0, 0.0]], 1.5, 5);
        assert_eq!(got, vec![1, 2, 3, 1, 1]);
        // Only the first `samples` are kept.
        assert_eq!(ball_query(&points, &[[2.0, 0.0, 0.0]], 10.0, 2), vec![0, 1]);
        // The boundary is excluded (strict), and nothing inside gives point 0.
        assert_eq!(ball_query(&points, &[[9.0, 0.0, 0.0]], 1.0, 2), vec![0, 0]);
        assert_eq!(ball_query(&points, &[[6.0, 0.0, 0.0]], 1.0, 2), vec![0, 0]);
        assert_eq!(ball_query(&points, &[[6.0, 0.0, 0.0]], 1.01, 2), vec![5, 5]);
    }

    #[test]
    fn three_nearest_weights_by_inverse_distance() {
        let known = line(5);
        let got = three_nearest(&[[1.0, 1.0, 0.0], [2.0, 0.0, 0.0]], &known);
        // (1, 1): point 1 at 1, points 0 and 2 at sqrt(2), the earlier first.
        assert_eq!(got[0].0, [1, 0, 2]);
        let r = [1.0, 1.0 / 2f32.sqrt(), 1.0 / 2f32.sqrt()];
        let total: f32 = r.iter().sum();
        for (w, r) in got[0].1.iter().zip(r) {
            assert!((w - r / total).abs() < 1e-6);
        }
        // A point on a known one takes (almost) all the weight.
        assert_eq!(got[1].0[0], 2);
        assert!(got[1].1[0] > 0.999_999);
        let sum: f32 = got[1].1.iter().sum();
        assert!((sum - 1.0).abs() < 1e-6);
    }
}
