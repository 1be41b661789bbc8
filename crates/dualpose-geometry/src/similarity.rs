//! Similarity transforms `x -> s R x + t` and NOCS 4x4 poses.

use nalgebra::{Matrix3, Matrix4, Vector3};

use crate::GeometryError;

/// `F = diag(-1, -1, 1)`: 180 degrees about the camera z axis, mapping the OpenCV camera frame to the
/// flipped frame of NOCS back-projection and the network, and back (it is its own inverse).
pub fn z180() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0))
}

/// A similarity transform `x -> scale * rotation * x + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Positive scale.
    pub scale: f64,
    /// Proper rotation.
    pub rotation: Matrix3<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
}

impl Similarity {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * p) + self.translation
    }

    /// The NOCS 4x4 pose `[[s R, t], [0, 0, 0, 1]]` with an exact `[0, 0, 0, 1]` last row.
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(self.rotation * self.scale));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// Splits a NOCS pose: `s = cbrt(det(sR))`, `R = sR / s`, `t` the last column. The last row must
    /// be exactly `[0, 0, 0, 1]`, as the reference evaluators require.
    pub fn from_matrix(m: &Matrix4<f64>) -> Result<Self, GeometryError> {
        let row = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
        if row != [0.0, 0.0, 0.0, 1.0] {
            return Err(GeometryError::NotHomogeneous { row });
        }
        if m.iter().any(|v| !v.is_finite()) {
            return Err(GeometryError::NonFinite {
                what: "pose matrix",
            });
        }
        let linear: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let det = linear.determinant();
        if det <= 0.0 {
            return Err(GeometryError::NonPositiveDeterminant { det });
        }
        let scale = det.cbrt();
        Ok(Self {
            scale,
            rotation: linear / scale,
            translation: m.fixed_view::<3, 1>(0, 3).into_owned(),
        })
    }

    /// The transform expressed in the other camera frame: `F * T` (rotation `F R`, translation
    /// `F t`). Maps a pose estimated in the flipped frame to the OpenCV frame and vice versa.
    pub fn flipped(&self) -> Self {
        let f = z180();
        Self {
            scale: self.scale,
            rotation: f * self.rotation,
            translation: f * self.translation,
        }
    }

    /// The inverse transform `x -> R^T (x - t) / s`.
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self {
            scale: 1.0 / self.scale,
            rotation: rt,
            translation: -(rt * self.translation) / self.scale,
        }
    }
}

/// Left-multiplies a 4x4 pose by `diag(-1, -1, 1, 1)` (the official `z_180 @ RT`).
pub fn flip_pose_matrix(m: &Matrix4<f64>) -> Matrix4<f64> {
    let f = Matrix4::from_diagonal(&nalgebra::Vector4::new(-1.0, -1.0, 1.0, 1.0));
    f * m
}
