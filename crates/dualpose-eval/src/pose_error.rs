//! Rotation and translation errors of a predicted pose against a GT pose.

use dualpose_geometry::nalgebra::{Matrix3, Matrix4, Vector3};

/// How the argument of `arccos` is clipped, which decides whether rounding can produce NaN.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ArccosClip {
    /// DualPoseNet: the symmetric (y-axis) branch is not clipped, the general branch is.
    #[default]
    DualPoseNet,
    /// NOCS: neither branch is clipped.
    Nocs,
    /// SPD: both branches are clipped to [-1, 1].
    Both,
}

/// Rotation error (degrees) and translation error (`|t1 - t2|`, in the unit of the poses).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseError {
    /// Rotation error in degrees; NaN where an unclipped arccos argument leaves [-1, 1].
    pub degrees: f64,
    /// Translation distance.
    pub distance: f64,
}

fn rotation_part(pose: &Matrix4<f64>) -> Matrix3<f64> {
    let sr: Matrix3<f64> = pose.fixed_view::<3, 3>(0, 0).into_owned();
    sr / sr.determinant().cbrt()
}

/// The reference `compute_RT_degree_cm_symmetry`: the scale is divided out with
/// `cbrt(det(sR))`; for symmetric objects only the direction of the y axis counts
/// (`arccos(y1 . y2 / (|y1| |y2|))`), otherwise the geodesic angle `arccos((tr(R1 R2^T) - 1) / 2)`.
pub fn pose_error(
    pred: &Matrix4<f64>,
    gt: &Matrix4<f64>,
    symmetric: bool,
    clip: ArccosClip,
) -> PoseError {
    let r1 = rotation_part(pred);
    let r2 = rotation_part(gt);
    let cosine = if symmetric {
        let y = Vector3::y();
        let (y1, y2) = (r1 * y, r2 * y);
        let c = y1.dot(&y2) / (y1.norm() * y2.norm());
        if clip == ArccosClip::Both {
            c.clamp(-1.0, 1.0)
        } else {
            c
        }
    } else {
        let c = ((r1 * r2.transpose()).trace() - 1.0) / 2.0;
        if clip == ArccosClip::Nocs {
            c
        } else {
            c.clamp(-1.0, 1.0)
        }
    };
    let t1: Vector3<f64> = pred.fixed_view::<3, 1>(0, 3).into_owned();
    let t2: Vector3<f64> = gt.fixed_view::<3, 1>(0, 3).into_owned();
    PoseError {
        degrees: cosine.acos().to_degrees(),
        distance: (t1 - t2).norm(),
    }
}
