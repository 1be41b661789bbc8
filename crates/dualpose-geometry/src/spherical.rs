//! Spherical signals of a centred point cloud: distance and colour of the farthest point per
//! ray, on the Driscoll-Healy grid (the project binning of network-spec section 9.6).

/// Distance and colour maps on an `n x n` grid, longitude-major: cell `(a, b)` (azimuth `a`,
/// colatitude `b`) is at index `a * n + b`, the official `[lon, colat, C]` order.
#[derive(Debug, Clone, PartialEq)]
pub struct SphericalMaps {
    /// Grid size.
    pub n: usize,
    /// Distance of the farthest point per cell, 0 where empty; `n * n` values.
    pub distance: Vec<f32>,
    /// Colour of that point, 0 where empty; `n * n * 3` values.
    pub colour: Vec<f32>,
    /// Number of non-empty cells.
    pub occupied: usize,
}

/// The cell `(a, b)` of a direction (not necessarily unit) and its distance `r`, computed in
/// float32 with the official operations in the official order (so that points near a bin edge
/// get the official indices too): `r = sqrt(x^2 + y^2 + z^2 + 1e-10)`,
/// `b = min(round(arccos(z / r) / f32(pi / n)), n - 1)`, `phi = atan2(y, x)` (plus `f32(2 pi)`
/// when negative) and `a = round(phi / f32(2 pi / n)) mod n`, rounding half to even as NumPy's
/// `around`. `arccos` and `atan2` are correctly rounded (evaluated in f64 on the f32 arguments,
/// then rounded), so the result does not depend on the platform's f32 math library. The two
/// documented differences from the official binning (network-spec 9.6: the south cap and
/// `y = 0, x < 0`) are kept.
pub fn cell_of(p: [f32; 3], n: usize) -> (usize, usize, f32) {
    let [x, y, z] = p;
    let r = (x * x + y * y + z * z + 1e-10f32).sqrt();
    let row_step = (std::f64::consts::PI / n as f64) as f32;
    let column_step = (2.0 * std::f64::consts::PI / n as f64) as f32;
    let theta = (f64::from((z / r).clamp(-1.0, 1.0)).acos()) as f32;
    let b = ((theta / row_step).round_ties_even() as usize).min(n - 1);
    let mut phi = f64::from(y).atan2(f64::from(x)) as f32;
    if phi < 0.0 {
        phi += (2.0 * std::f64::consts::PI) as f32;
    }
    let a = ((phi / column_step).round_ties_even() as usize) % n;
    (a, b, r)
}

/// Bins centred points with their colours: each cell keeps the point with the largest distance
/// (ties go to the later point). `points` and `colours` have the same length; `n >= 2`.
pub fn bin_points(points: &[[f32; 3]], colours: &[[f32; 3]], n: usize) -> SphericalMaps {
    let n = n.max(2);
    let mut distance = vec![0.0f32; n * n];
    let mut colour = vec![0.0f32; n * n * 3];
    let mut filled = vec![false; n * n];
    for (p, c) in points.iter().zip(colours) {
        let (a, b, r) = cell_of(*p, n);
        let cell = a * n + b;
        if !filled[cell] || distance[cell] <= r {
            filled[cell] = true;
            distance[cell] = r;
            colour[cell * 3..cell * 3 + 3].copy_from_slice(c);
        }
    }
    let occupied = filled.iter().filter(|&&f| f).count();
    SphericalMaps {
        n,
        distance,
        colour,
        occupied,
    }
}

/// VI-Net's binning (the official `Feat2Smap` and its `sphericalmap` kernel): each cell keeps
/// the point of the largest distance `r` with `0 < r <= max_radius` (0.6 officially); points
/// farther out are dropped. The cells are [`cell_of`]'s, so the two documented differences from
/// the official indices hold here too (the official kernel wraps the south cap's rows to row 0).
/// On equal distances the earlier point wins: the official kernel keeps a strictly larger one,
/// in whatever order its threads run; this fixes that order to the points'.
pub fn bin_points_within(
    points: &[[f32; 3]],
    colours: &[[f32; 3]],
    n: usize,
    max_radius: f32,
) -> SphericalMaps {
    let n = n.max(2);
    let mut distance = vec![0.0f32; n * n];
    let mut colour = vec![0.0f32; n * n * 3];
    for (p, c) in points.iter().zip(colours) {
        let (a, b, r) = cell_of(*p, n);
        let cell = a * n + b;
        if r <= max_radius && r > distance[cell] {
            distance[cell] = r;
            colour[cell * 3..cell * 3 + 3].copy_from_slice(c);
        }
    }
    let occupied = distance.iter().filter(|&&d| d > 0.0).count();
    SphericalMaps {
        n,
        distance,
        colour,
        occupied,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_checkable_cells() {
        let n = 64;
        let cell = |p: [f32; 3]| {
            let (a, b, _) = cell_of(p, n);
            (a, b)
        };
        // +z is the north pole (row 0), -z the southernmost row, +x column 0 on the equator.
        assert_eq!(cell([0.0, 0.0, 1.0]), (0, 0));
        assert_eq!(cell([0.0, 0.0, -2.0]).1, n - 1);
        assert_eq!(cell([1.0, 0.0, 0.0]), (0, n / 2));
        assert_eq!(cell([0.0, 1.0, 0.0]).0, n / 4);
        assert_eq!(cell([-1.0, 0.0, 0.0]).0, n / 2, "y = 0, x < 0 is phi = pi");
        assert_eq!(cell([0.0, -1.0, 0.0]).0, 3 * n / 4);
        // Just below 2 pi wraps to column 0.
        assert_eq!(cell([1.0, -1e-6, 0.0]).0, 0);
        let (_, _, r) = cell_of([3.0, 0.0, 4.0], n);
        assert!((r - 5.0).abs() < 1e-6);
    }

    #[test]
    fn farthest_point_wins_and_ties_go_to_the_later_point() {
        let points = [
            [0.0, 0.0, 0.5],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, 0.7],
            [0.0, 0.0, 1.0],
        ];
        let colours = [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.5, 0.5, 0.5],
        ];
        let maps = bin_points(&points, &colours, 8);
        assert_eq!(maps.occupied, 1);
        assert!((maps.distance[0] - 1.0).abs() < 1e-6);
        assert_eq!(&maps.colour[0..3], &[0.5, 0.5, 0.5]);
        assert_eq!(maps.distance.iter().filter(|&&d| d > 0.0).count(), 1);
    }

    #[test]
    fn vinet_binning_keeps_the_farthest_point_within_the_radius_and_the_first_of_equals() {
        let points = [
            [0.0, 0.0, 0.5],
            [0.0, 0.0, 0.55],
            [0.0, 0.0, 0.7],
            [0.0, 0.0, 0.55],
            [0.3, 0.0, 0.0],
        ];
        let colours = [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.5, 0.5, 0.5],
            [0.2, 0.2, 0.2],
        ];
        let maps = bin_points_within(&points, &colours, 8, 0.6);
        assert_eq!(maps.occupied, 2);
        assert!(
            (maps.distance[0] - 0.55).abs() < 1e-6,
            "0.7 is beyond the radius"
        );
        assert_eq!(
            &maps.colour[0..3],
            &[0.0, 1.0, 0.0],
            "the first of two equals"
        );
        let equator = 4; // azimuth 0, colatitude pi/2
        assert!((maps.distance[equator] - 0.3).abs() < 1e-6);
        let all_far = bin_points_within(&points[2..3], &colours[2..3], 8, 0.6);
        assert_eq!(all_far.occupied, 0);
        assert!(all_far.distance.iter().all(|&d| d == 0.0));
    }
}
