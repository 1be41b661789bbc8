//! Box corners and the NOCS-style 3D IoU, in the `legacy` and `fixed` variants.

use std::fmt;
use std::str::FromStr;

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

use crate::rotation::rot_y;

/// The centre and extents of the axis-aligned box of `points` (the tight box of a model, whose
/// centre the network's translation refers to); `None` for no point.
pub fn tight_box(points: &[Vector3<f64>]) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let first = *points.first()?;
    let (lo, hi) = points
        .iter()
        .fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    Some(((lo + hi) / 2.0, hi - lo))
}

/// Which 3D IoU to compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IouMode {
    /// The NOCS evaluator's version (max/min over x, y, z per corner). Every published NOCS-family
    /// number up to 2023 uses it, DualPoseNet's included. It can be NaN.
    #[default]
    Legacy,
    /// The corrected axis-aligned IoU in the camera frame (CATRE, ECCV 2022).
    Fixed,
}

impl fmt::Display for IouMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Legacy => "legacy",
            Self::Fixed => "fixed",
        })
    }
}

impl FromStr for IouMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "legacy" => Ok(Self::Legacy),
            "fixed" => Ok(Self::Fixed),
            other => Err(format!(
                "unknown IoU mode {other:?}: expected legacy or fixed"
            )),
        }
    }
}

/// Number of rotations about y tried for symmetric objects.
pub const SYMMETRIC_STEPS: usize = 20;

/// The 8 corners `(+-e_x/2, +-e_y/2, +-e_z/2)` in the NOCS order
/// `(+,+,+), (+,+,-), (-,+,+), (-,+,-), (+,-,+), (+,-,-), (-,-,+), (-,-,-)`.
pub fn box_corners(extents: &Vector3<f64>) -> [Vector3<f64>; 8] {
    let h = extents / 2.0;
    let signs = [
        (1., 1., 1.),
        (1., 1., -1.),
        (-1., 1., 1.),
        (-1., 1., -1.),
        (1., -1., 1.),
        (1., -1., -1.),
        (-1., -1., 1.),
        (-1., -1., -1.),
    ];
    signs.map(|(sx, sy, sz)| Vector3::new(sx * h.x, sy * h.y, sz * h.z))
}

/// Corners transformed by a 4x4 pose (homogeneous, divided by w).
pub fn transformed_corners(pose: &Matrix4<f64>, extents: &Vector3<f64>) -> [Vector3<f64>; 8] {
    box_corners(extents).map(|c| {
        let p = pose * Vector4::new(c.x, c.y, c.z, 1.0);
        Vector3::new(p.x / p.w, p.y / p.w, p.z / p.w)
    })
}

/// IoU of two transformed boxes without any symmetry handling (the reference `asymmetric_3d_iou`).
pub fn asymmetric_iou(
    pose_1: &Matrix4<f64>,
    pose_2: &Matrix4<f64>,
    extents_1: &Vector3<f64>,
    extents_2: &Vector3<f64>,
    mode: IouMode,
) -> f64 {
    let b1 = transformed_corners(pose_1, extents_1);
    let b2 = transformed_corners(pose_2, extents_2);
    match mode {
        IouMode::Legacy => {
            // One "extent" per corner: max and min over that corner's x, y, z.
            let extent = |b: &[Vector3<f64>; 8]| b.map(|c| (c.max(), c.min()));
            iou_of_ranges(&extent(&b1), &extent(&b2))
        }
        IouMode::Fixed => {
            let extent = |b: &[Vector3<f64>; 8]| {
                [0, 1, 2].map(|axis| {
                    let values = b.iter().map(|c| c[axis]);
                    (
                        values.clone().fold(f64::NEG_INFINITY, f64::max),
                        values.fold(f64::INFINITY, f64::min),
                    )
                })
            };
            iou_of_ranges(&extent(&b1), &extent(&b2))
        }
    }
}

/// `inter / (vol_1 + vol_2 - inter)` for boxes given as `(max, min)` per dimension, with
/// `inter = 0` when any overlap is negative, exactly as the reference (so 0/0 is NaN).
fn iou_of_ranges(r1: &[(f64, f64)], r2: &[(f64, f64)]) -> f64 {
    let overlaps: Vec<f64> = r1
        .iter()
        .zip(r2)
        .map(|(a, b)| a.0.min(b.0) - a.1.max(b.1))
        .collect();
    let min_overlap = overlaps.iter().copied().fold(f64::INFINITY, f64::min);
    let inter = if min_overlap < 0.0 {
        0.0
    } else {
        overlaps.iter().product()
    };
    let vol = |r: &[(f64, f64)]| r.iter().map(|(mx, mn)| mx - mn).product::<f64>();
    inter / (vol(r1) + vol(r2) - inter)
}

/// The 4x4 rotation about y used by the symmetric maximum.
fn y_rotation_4(angle: f64) -> Matrix4<f64> {
    let r: Matrix3<f64> = rot_y(angle);
    r.to_homogeneous()
}

/// The NOCS 3D IoU of a prediction against a GT (`compute_3d_iou_new`). For `symmetric` objects
/// (bottle, bowl, can, and mugs with the handle hidden, when the classes agree) it is the maximum
/// over 20 rotations of the prediction about its own y axis, starting from 0 and ignoring NaN
/// candidates (Python's `max(running, value)`), so all-NaN gives 0.
pub fn iou_3d(
    pose_pred: &Matrix4<f64>,
    pose_gt: &Matrix4<f64>,
    scales_pred: &Vector3<f64>,
    scales_gt: &Vector3<f64>,
    symmetric: bool,
    mode: IouMode,
) -> f64 {
    if !symmetric {
        return asymmetric_iou(pose_pred, pose_gt, scales_pred, scales_gt, mode);
    }
    let mut best = 0.0;
    for i in 0..SYMMETRIC_STEPS {
        let angle = 2.0 * std::f64::consts::PI * i as f64 / SYMMETRIC_STEPS as f64;
        let rotated = pose_pred * y_rotation_4(angle);
        let value = asymmetric_iou(&rotated, pose_gt, scales_pred, scales_gt, mode);
        if value > best {
            best = value;
        }
    }
    best
}
