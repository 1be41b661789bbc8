//! VI-Net's training targets and input maps, on the host (no Burn): the rotation in the
//! network's axis order, its viewpoint bins, the official jitter of the bins, and the maps of
//! normalised points.

use std::f64::consts::PI;

use dualpose_geometry::spherical::{SphericalMaps, bin_points_within};
use rand::Rng;

use super::viewpoint::ViewpointBins;

/// The largest distance the input maps keep (points are divided by the object's diagonal
/// first), as the official kernel.
pub const MAX_RADIUS: f32 = 0.6;

/// Row-major 3x3 rotation.
pub type Rotation = [[f64; 3]; 3];

/// The rotation in the network's axis order: the official `rotation[:, (2, 0, 1)]`, whose
/// columns are the object's z, x and y axes, so that the viewpoint (the third column) is the
/// object's up axis y.
pub fn to_network_axes(r: &Rotation) -> Rotation {
    r.map(|row| [row[2], row[0], row[1]])
}

/// The inverse of [`to_network_axes`] (the official `pred_rotation[:, :, (1, 2, 0)]`).
pub fn from_network_axes(r: &Rotation) -> Rotation {
    r.map(|row| [row[1], row[2], row[0]])
}

/// The rotation target of one instance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotationTarget {
    /// The object-to-camera rotation in the network's axis order (canonicalised about y for a
    /// symmetric category).
    pub rotation: Rotation,
    /// Its viewpoint bins.
    pub bins: ViewpointBins,
}

/// The target of an object-to-camera rotation `r` on `m` bins. A symmetric category's rotation
/// is first canonicalised about its y axis (`r S` as the official dataset does, the same
/// canonical rotation as `dualpose_geometry::rotation::canonicalise_symmetric` of `r^T`).
/// `None` where that canonicalisation is undefined.
///
/// The bins are those of `v`, the third column of the reordered rotation: azimuth
/// `atan2(v_y, v_x)` in `[0, 2 pi)` and colatitude `arccos(v_z)`, `floor(angle / range * m)`,
/// clamped to `m - 1` (the official `int` gives `m` at colatitude pi).
pub fn rotation_target(r: &Rotation, symmetric: bool, m: usize) -> Option<RotationTarget> {
    let r = if symmetric {
        let tx = r[0][0] + r[2][2];
        let ty = r[0][2] - r[2][0];
        let norm = (tx * tx + ty * ty).sqrt();
        if norm < 1e-12 || !norm.is_finite() {
            return None;
        }
        let (c, s) = (tx / norm, ty / norm);
        let s_map = [[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]];
        multiply(r, &s_map)
    } else {
        *r
    };
    let rotation = to_network_axes(&r);
    let v = [rotation[0][2], rotation[1][2], rotation[2][2]];
    let length = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() + 1e-8;
    let mut azimuth = (v[1] / length).atan2(v[0] / length);
    if v[1] < 0.0 {
        azimuth += 2.0 * PI;
    }
    let colatitude = (v[2] / length).clamp(-1.0, 1.0).acos();
    let bin = |angle: f64, range: f64| ((angle / range * m as f64) as usize).min(m - 1);
    Some(RotationTarget {
        rotation,
        bins: ViewpointBins {
            azimuth: bin(azimuth, 2.0 * PI),
            colatitude: bin(colatitude, PI),
        },
    })
}

fn multiply(a: &Rotation, b: &Rotation) -> Rotation {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

/// The official jitter of the ground-truth bins the I-branch trains in: each bin, with
/// probability 1/2, moves by an offset drawn uniformly from -3..=2, then is clamped to the
/// sphere.
pub fn jitter_bins(bins: ViewpointBins, m: usize, rng: &mut impl Rng) -> ViewpointBins {
    let mut jitter = |bin: usize| {
        let shift = rng.random_range(-3i64..3);
        let shift = if rng.random_bool(0.5) { shift } else { 0 };
        (bin as i64 + shift).clamp(0, m as i64 - 1) as usize
    };
    ViewpointBins {
        azimuth: jitter(bins.azimuth),
        colatitude: jitter(bins.colatitude),
    }
}

/// The input maps of points already centred by the translation and divided by the object's
/// diagonal, with their colours: [`bin_points_within`] at [`MAX_RADIUS`], laid out channel-first
/// as the network reads them: distance `[n, n]` and colour `[3, n, n]`, rows colatitude and
/// columns azimuth.
pub fn input_maps(points: &[[f32; 3]], colours: &[[f32; 3]], n: usize) -> (Vec<f32>, Vec<f32>) {
    channel_first(&bin_points_within(points, colours, n, MAX_RADIUS))
}

/// Binned maps (longitude-major, `a * n + b`) as channel-first `[n, n]` and `[3, n, n]` arrays
/// (`row * n + column`, rows colatitude `b`, columns azimuth `a`).
pub fn channel_first(maps: &SphericalMaps) -> (Vec<f32>, Vec<f32>) {
    let n = maps.n;
    let mut distance = vec![0.0f32; n * n];
    let mut colour = vec![0.0f32; 3 * n * n];
    for a in 0..n {
        for b in 0..n {
            let cell = a * n + b;
            distance[b * n + a] = maps.distance[cell];
            for c in 0..3 {
                colour[c * n * n + b * n + a] = maps.colour[cell * 3 + c];
            }
        }
    }
    (distance, colour)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rot_x(a: f64) -> Rotation {
        let (s, c) = a.sin_cos();
        [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
    }

    fn rot_y(a: f64) -> Rotation {
        let (s, c) = a.sin_cos();
        [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    }

    #[test]
    fn the_axis_order_round_trips_and_puts_the_up_axis_last() {
        let r = multiply(&rot_x(0.3), &rot_y(1.1));
        let n = to_network_axes(&r);
        assert_eq!(from_network_axes(&n), r);
        for i in 0..3 {
            assert_eq!(n[i][2], r[i][1], "third column = object y");
        }
    }

    #[test]
    fn bins_of_known_viewpoints() {
        // Identity: the up axis is camera +y: azimuth pi/2, colatitude pi/2.
        let t = rotation_target(&rot_x(0.0), false, 32).expect("target");
        assert_eq!(
            t.bins,
            ViewpointBins {
                azimuth: 8,
                colatitude: 16
            }
        );
        // A quarter turn about x takes y to +z: colatitude 0.
        let t = rotation_target(&rot_x(std::f64::consts::FRAC_PI_2), false, 32).expect("target");
        assert_eq!(t.bins.colatitude, 0);
        // The bin centre's viewpoint rotation has the up axis within half a bin.
        let r = multiply(&rot_x(0.7), &rot_y(-2.0));
        let t = rotation_target(&r, false, 32).expect("target");
        let vp = t.bins.rotation(32);
        let up = [r[0][1], r[1][1], r[2][1]];
        let cos = vp[0][2] * up[0] + vp[1][2] * up[1] + vp[2][2] * up[2];
        assert!(cos.acos() < 2.0 * PI / 32.0, "{}", cos.acos());
    }

    #[test]
    fn symmetric_targets_ignore_turns_about_the_up_axis() {
        let base = multiply(&rot_x(0.4), &rot_y(0.2));
        let a = rotation_target(&base, true, 32).expect("target");
        let b = rotation_target(&multiply(&base, &rot_y(1.3)), true, 32).expect("target");
        for i in 0..3 {
            for j in 0..3 {
                assert!((a.rotation[i][j] - b.rotation[i][j]).abs() < 1e-9);
            }
        }
        assert_eq!(a.bins, b.bins);
        let plain = rotation_target(&multiply(&base, &rot_y(1.3)), false, 32).expect("target");
        assert!((plain.rotation[0][0] - b.rotation[0][0]).abs() > 1e-3);
    }

    #[test]
    fn jitter_stays_on_the_sphere_and_within_its_range() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut moved = 0;
        for _ in 0..2000 {
            let b = ViewpointBins {
                azimuth: 1,
                colatitude: 14,
            };
            let j = jitter_bins(b, 16, &mut rng);
            assert!(j.azimuth <= 3 && j.colatitude <= 15 && j.colatitude >= 11);
            moved += usize::from(j != b);
        }
        // P(unmoved) = 1/2 + 1/2 * (1/6) per bin.
        assert!((800..1300).contains(&moved), "{moved}");
    }

    #[test]
    fn maps_are_channel_first_with_colatitude_rows() {
        // +x at colatitude pi/2 (row n/2), azimuth 0 (column 0); +y at column n/4.
        let points = [[0.3, 0.0, 0.0], [0.0, 0.2, 0.0]];
        let colours = [[1.0, 0.5, 0.25], [0.1, 0.2, 0.3]];
        let n = 8;
        let (d, c) = input_maps(&points, &colours, n);
        assert!((d[(n / 2) * n] - 0.3).abs() < 1e-6);
        assert!((d[(n / 2) * n + n / 4] - 0.2).abs() < 1e-6);
        assert!((c[2 * n * n + (n / 2) * n] - 0.25).abs() < 1e-6);
        assert_eq!(d.iter().filter(|&&v| v > 0.0).count(), 2);
    }
}
