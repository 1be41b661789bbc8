//! From a frame's masked pixels to the observed points of one object.

use dualpose_geometry::camera::{Intrinsics, flip};
use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::symmetry::Symmetry;
use dualpose_geometry::umeyama::{AlignmentFailure, RansacAlignment, RansacConfig, ransac_umeyama};
use rand::Rng;

use crate::nocs::{CoordMap, DepthMap, Frame, RgbImage};

/// The pixels of one instance that have depth, with what each pixel observes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct InstancePixels {
    /// `(row, column)` of each pixel.
    pub pixels: Vec<(u32, u32)>,
    /// Back-projected points in the OpenCV camera frame, metres.
    pub points: Vec<Vector3<f64>>,
    /// RGB of each pixel.
    pub colours: Vec<[u8; 3]>,
    /// Decoded NOCS coordinate of each pixel, in [0, 1].
    pub nocs: Vec<[f32; 3]>,
}

impl InstancePixels {
    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    /// Whether no pixel has both the mask and depth.
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    /// The network's view of the pixels: points in the flipped frame (x, y negated; metres,
    /// not centred) and colours normalised as `(rgb - mean) / 255`.
    pub fn network_points(&self) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let flipped = self
            .points
            .iter()
            .map(|p| flip(p).map(|v| v as f32).into())
            .collect();
        (flipped, self.colours.iter().map(normalise_colour).collect())
    }
}

/// `(rgb - RGB_MEAN) / 255` (network-spec section 3.3).
pub fn normalise_colour(c: &[u8; 3]) -> [f32; 3] {
    [0, 1, 2].map(|k| (f32::from(c[k]) - RGB_MEAN[k]) / 255.0)
}

/// A normalised colour ([`normalise_colour`]) back in `[0, 1]` (clamped).
pub fn unit_colour(c: &[f32]) -> [f32; 3] {
    std::array::from_fn(|k| (c[k] + RGB_MEAN[k] / 255.0).clamp(0.0, 1.0))
}

/// A colour in `[0, 1]` normalised as [`normalise_colour`] normalises 8-bit ones.
pub fn normalise_unit_colour(c: &[f32; 3]) -> [f32; 3] {
    std::array::from_fn(|k| c[k] - RGB_MEAN[k] / 255.0)
}

/// The pixels where the mask equals `instance_id` and the depth is positive.
pub fn instance_pixels(frame: &Frame, instance_id: u8, intrinsics: &Intrinsics) -> InstancePixels {
    masked_pixels(
        &frame.color,
        &frame.depth,
        |index| frame.mask.ids[index] == instance_id,
        Some(&frame.coord),
        intrinsics,
    )
}

/// The pixels (row-major order) where `in_mask(index)` holds and the depth is positive, for any
/// dataset (YCB-Video labels, LineMOD masks, detections). Without a coordinate map the NOCS
/// coordinates are zero.
pub fn masked_pixels(
    color: &RgbImage,
    depth: &DepthMap,
    in_mask: impl Fn(usize) -> bool,
    coord: Option<&CoordMap>,
    intrinsics: &Intrinsics,
) -> InstancePixels {
    let width = depth.width as usize;
    let mut out = InstancePixels::default();
    for (index, &d) in depth.millimetres.iter().enumerate() {
        if d == 0 || !in_mask(index) {
            continue;
        }
        let (row, column) = (index / width, index % width);
        out.pixels.push((row as u32, column as u32));
        out.points
            .push(intrinsics.backproject(column as f64, row as f64, f64::from(d) / 1000.0));
        let c = color
            .data
            .get(3 * index..3 * index + 3)
            .unwrap_or(&[0, 0, 0]);
        out.colours.push([c[0], c[1], c[2]]);
        out.nocs.push(
            coord
                .and_then(|m| m.data.get(index).copied())
                .unwrap_or([0.0; 3]),
        );
    }
    out
}

/// The pose of an instance from its coordinate map, as the official CAMERA target derivation:
/// RANSAC-Umeyama from `nocs - 0.5` to the back-projected points. The similarity maps NOCS
/// coordinates minus 0.5 to the OpenCV camera frame in metres.
pub fn pose_from_coord<R: Rng + ?Sized>(
    pixels: &InstancePixels,
    rng: &mut R,
) -> Result<RansacAlignment, AlignmentFailure> {
    let source: Vec<Vector3<f64>> = pixels
        .nocs
        .iter()
        .map(|c| Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2])).add_scalar(-0.5))
        .collect();
    ransac_umeyama(&source, &pixels.points, &RansacConfig::default(), rng)
}

/// Mean RGB subtracted before the division by 255 (network-spec section 3.3).
pub const RGB_MEAN: [f32; 3] = [123.7, 116.8, 103.9];

/// Settings of the instance pipeline (the official values by default).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PipelineConfig {
    /// Spherical grid size n (maps are n x n).
    pub grid: usize,
    /// Points sampled for the implicit decoder.
    pub n_points: usize,
    /// Instances with fewer pixels (mask and depth) are skipped.
    pub min_points: usize,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            grid: 64,
            n_points: 1024,
            min_points: 64,
        }
    }
}

/// The network input of one instance (flipped camera frame, metres, centred).
#[derive(Debug, Clone, PartialEq)]
pub struct Observed {
    /// Distance map, longitude-major `[n_lon, n_colat]`.
    pub dis: Vec<f32>,
    /// Normalised colour map, `[n_lon, n_colat, 3]`.
    pub rgb: Vec<f32>,
    /// `n_points` centred points.
    pub points: Vec<[f32; 3]>,
    /// The normalised colour of each point (as the colour map's cells), `n_points` values:
    /// what a model that builds its own maps from the points needs (VI-Net).
    pub colours: Vec<[f32; 3]>,
    /// The centroid that was subtracted (flipped frame).
    pub centroid: Vector3<f64>,
    /// Pixels the instance had.
    pub pixel_count: usize,
}

/// Why an instance yields no record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Skip {
    /// Fewer pixels with mask and depth than `min_points`.
    TooFewPoints {
        /// The pixels it had.
        count: usize,
    },
}

/// Network input from an instance's pixels: flipped frame (x, y negated), centring, spherical
/// maps of distance and normalised colour, and `n_points` points drawn without replacement when
/// there are more pixels than that, with replacement otherwise (as the official code).
pub fn observe<R: Rng + ?Sized>(
    pixels: &InstancePixels,
    config: &PipelineConfig,
    rng: &mut R,
) -> Result<Observed, Skip> {
    let count = pixels.len();
    if count < config.min_points.max(1) {
        return Err(Skip::TooFewPoints { count });
    }
    let flipped: Vec<Vector3<f64>> = pixels.points.iter().map(flip).collect();
    let centroid = flipped.iter().sum::<Vector3<f64>>() / count as f64;
    let centred: Vec<[f32; 3]> = flipped
        .iter()
        .map(|p| {
            let c = p - centroid;
            [c.x as f32, c.y as f32, c.z as f32]
        })
        .collect();
    let colours: Vec<[f32; 3]> = pixels.colours.iter().map(normalise_colour).collect();
    let maps = dualpose_geometry::spherical::bin_points(&centred, &colours, config.grid);
    let sampled = sample_indices(count, config.n_points, rng);
    Ok(Observed {
        dis: maps.distance,
        rgb: maps.colour,
        points: sampled.iter().map(|&i| centred[i]).collect(),
        colours: sampled.iter().map(|&i| colours[i]).collect(),
        centroid,
        pixel_count: count,
    })
}

/// `k` indices of `0..n`: distinct (a partial Fisher-Yates shuffle) when `n > k`, drawn with
/// replacement otherwise.
pub fn sample_indices<R: Rng + ?Sized>(n: usize, k: usize, rng: &mut R) -> Vec<usize> {
    if n > k {
        let mut all: Vec<usize> = (0..n).collect();
        for i in 0..k {
            let j = rng.random_range(i..n);
            all.swap(i, j);
        }
        all.truncate(k);
        all
    } else {
        (0..k).map(|_| rng.random_range(0..n)).collect()
    }
}

/// Regression targets of one instance (network-spec section 4.2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Targets {
    /// t* = t - c, flipped frame, metres.
    pub translation: [f32; 3],
    /// s* = scale * unit extents, metres.
    pub size: [f32; 3],
    /// q* (w, x, y, z) of the camera-to-object rotation, canonicalised for bottle, bowl, can.
    pub quaternion: [f32; 4],
}

/// The targets for an instance from its pose (NOCS coordinates minus 0.5 to the OpenCV camera
/// frame in metres; from the labels or [`pose_from_coord`]), the model's unit-diagonal extents,
/// the model's symmetry, by which the rotation is canonicalised (NOCS bottle, bowl, can:
/// [`Symmetry::ABOUT_Y`], see [`dualpose_geometry::datasets::Dataset::is_symmetric`]; instance-level objects: the symmetry
/// found in their model), and the centroid of [`Observed`]. `None` for a symmetric instance
/// whose canonicalisation is undefined
/// ([`dualpose_geometry::rotation::symmetric_canonicaliser`]).
pub fn targets(
    pose: &dualpose_geometry::similarity::Similarity,
    unit_extents: &Vector3<f64>,
    symmetry: &Symmetry,
    centroid: &Vector3<f64>,
) -> Option<Targets> {
    let flipped = pose.flipped();
    let r = symmetry.canonicalise(&flipped.rotation.transpose())?;
    let q = dualpose_geometry::rotation::matrix_to_quat_wxyz(&r);
    let t = flipped.translation - centroid;
    let s = unit_extents * pose.scale;
    Some(Targets {
        translation: [t.x as f32, t.y as f32, t.z as f32],
        size: [s.x as f32, s.y as f32, s.z as f32],
        quaternion: q.map(|v| v as f32),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualpose_geometry::nalgebra::Matrix3;
    use dualpose_geometry::rotation::{quat_wxyz_to_matrix, rot_y};
    use dualpose_geometry::similarity::Similarity;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn pixels_at(points: &[[f64; 3]]) -> InstancePixels {
        InstancePixels {
            pixels: vec![(0, 0); points.len()],
            points: points
                .iter()
                .map(|p| Vector3::new(p[0], p[1], p[2]))
                .collect(),
            colours: vec![[124, 117, 104]; points.len()],
            nocs: vec![[0.5; 3]; points.len()],
        }
    }

    #[test]
    fn a_point_in_front_of_the_centroid_lands_on_the_north_pole() {
        // Camera-frame points: the centroid is at z = 1; the first point is 0.1 m further along
        // +z, which the flip keeps, so it falls in row 0 of the grid; the second point is 0.1 m
        // along camera +x, which becomes flipped -x: colatitude pi/2, azimuth pi (column n/2).
        let points = [
            [0.0, 0.0, 1.1],
            [0.1, 0.0, 1.0],
            [-0.1, 0.0, 1.0],
            [0.0, 0.0, 0.9],
        ];
        let config = PipelineConfig {
            grid: 8,
            n_points: 6,
            min_points: 4,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let observed = observe(&pixels_at(&points), &config, &mut rng).unwrap();
        assert!((observed.centroid - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-12);
        let n = 8;
        // (azimuth, colatitude) of the filled cells; the azimuth of a pole is arbitrary.
        let filled: Vec<(usize, usize)> = (0..n * n)
            .filter(|&i| (observed.dis[i] - 0.1).abs() < 1e-6)
            .map(|i| (i / n, i % n))
            .collect();
        assert_eq!(observed.dis.iter().filter(|d| **d > 0.0).count(), 4);
        assert!(filled.iter().any(|c| c.1 == 0), "north pole: {filled:?}");
        assert!(filled.iter().any(|c| c.1 == n - 1), "south row: {filled:?}");
        assert!(filled.contains(&(n / 2, n / 2)), "flipped -x: {filled:?}");
        assert!(filled.contains(&(0, n / 2)), "flipped +x: {filled:?}");
        // Colour (124, 117, 104) normalises to about (0.3, 0.2, 0.1) / 255.
        assert!((observed.rgb[3 * (n / 2)] - 0.3 / 255.0).abs() < 1e-6);
        // Four pixels, six samples: with replacement.
        assert_eq!(observed.points.len(), 6);
        let too_few = PipelineConfig {
            min_points: 5,
            ..config
        };
        assert_eq!(
            observe(&pixels_at(&points), &too_few, &mut rng),
            Err(Skip::TooFewPoints { count: 4 })
        );
    }

    #[test]
    fn sampling_is_distinct_when_there_are_enough_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut s = sample_indices(100, 40, &mut rng);
        s.sort_unstable();
        s.dedup();
        assert_eq!(s.len(), 40);
        assert!(sample_indices(3, 10, &mut rng).iter().all(|&i| i < 3));
    }

    #[test]
    fn targets_decode_back_to_the_pose() {
        let rotation = rot_y(0.7) * dualpose_geometry::rotation::rot_x(0.3);
        let pose = Similarity {
            scale: 0.3,
            rotation,
            translation: Vector3::new(0.1, -0.05, 0.8),
        };
        let extents = Vector3::new(0.6, 0.64, 0.48);
        let centroid = Vector3::new(-0.09, 0.06, 0.82);
        let t = targets(&pose, &extents, &Symmetry::None, &centroid).expect("targets");
        // Decoding (network-spec 4.5): R = quat2mat(q)^T in the flipped frame, t = t* + c.
        let q = t.quaternion.map(f64::from);
        let r_flipped = quat_wxyz_to_matrix(q).transpose();
        let f = Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0));
        assert!((f * r_flipped - rotation).norm() < 1e-6);
        let t_flipped = Vector3::new(
            f64::from(t.translation[0]),
            f64::from(t.translation[1]),
            f64::from(t.translation[2]),
        ) + centroid;
        assert!((f * t_flipped - pose.translation).norm() < 1e-6);
        assert!((f64::from(t.size[1]) - 0.3 * 0.64).abs() < 1e-6);
        // A symmetric class keeps only the y axis.
        let spun = Similarity {
            rotation: rotation * rot_y(1.1),
            ..pose
        };
        let a = targets(&pose, &extents, &Symmetry::ABOUT_Y, &centroid)
            .expect("a")
            .quaternion;
        let b = targets(&spun, &extents, &Symmetry::ABOUT_Y, &centroid)
            .expect("b")
            .quaternion;
        for k in 0..4 {
            assert!((a[k] - b[k]).abs() < 1e-5, "{a:?} vs {b:?}");
        }
        // A pose whose camera-to-object rotation is a half turn about x (in the flipped frame)
        // has no canonical form: no targets for a symmetric class, the plain ones otherwise.
        let f = Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0));
        let degenerate = Similarity {
            rotation: f * dualpose_geometry::rotation::rot_x(std::f64::consts::PI),
            ..pose
        };
        assert!(targets(&degenerate, &extents, &Symmetry::ABOUT_Y, &centroid).is_none());
        assert!(targets(&degenerate, &extents, &Symmetry::None, &centroid).is_some());
    }
}
