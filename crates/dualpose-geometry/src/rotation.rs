//! Rotation matrices, quaternions (w, x, y, z) and the symmetric canonicalisation.

use nalgebra::{Matrix3, Vector3};

/// Rotation by `angle` radians about the x axis.
pub fn rot_x(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Rotation by `angle` radians about the y axis: `[[c, 0, s], [0, 1, 0], [-s, 0, c]]`.
pub fn rot_y(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation by `angle` radians about the z axis.
pub fn rot_z(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Rotation matrix of the quaternion `q = (w, x, y, z)` (Hamilton convention, as
/// `transforms3d.quaternions.quat2mat`). The quaternion is normalised first; a zero quaternion
/// gives the identity, as `quat2mat` does.
pub fn quat_wxyz_to_matrix(q: [f64; 4]) -> Matrix3<f64> {
    let norm2 = q.iter().map(|v| v * v).sum::<f64>();
    if norm2 < f64::EPSILON || !norm2.is_finite() {
        return Matrix3::identity();
    }
    let s = 2.0 / norm2;
    let [w, x, y, z] = q;
    Matrix3::new(
        1.0 - s * (y * y + z * z),
        s * (x * y - w * z),
        s * (x * z + w * y),
        s * (x * y + w * z),
        1.0 - s * (x * x + z * z),
        s * (y * z - w * x),
        s * (x * z - w * y),
        s * (y * z + w * x),
        1.0 - s * (x * x + y * y),
    )
}

/// Quaternion `(w, x, y, z)` of a rotation matrix, exactly as the official targets
/// (`autolab_core.RigidTransform(rotation=r).quaternion`, Shepperd's method): `w > 0` when the
/// trace is positive, otherwise the component of the largest diagonal entry is positive.
pub fn matrix_to_quat_wxyz(r: &Matrix3<f64>) -> [f64; 4] {
    let trace = r[(0, 0)] + r[(1, 1)] + r[(2, 2)];
    if trace > 0.0 {
        let t = trace + 1.0;
        let s = 0.5 / t.sqrt();
        [
            s * t,
            s * (r[(2, 1)] - r[(1, 2)]),
            s * (r[(0, 2)] - r[(2, 0)]),
            s * (r[(1, 0)] - r[(0, 1)]),
        ]
    } else {
        let mut i = 0;
        if r[(1, 1)] > r[(0, 0)] {
            i = 1;
        }
        if r[(2, 2)] > r[(i, i)] {
            i = 2;
        }
        let j = (i + 1) % 3;
        let k = (j + 1) % 3;
        let t = r[(i, i)] - r[(j, j)] - r[(k, k)] + 1.0;
        let s = 0.5 / t.sqrt();
        let mut v = [0.0; 3];
        v[i] = s * t;
        v[j] = s * (r[(i, j)] + r[(j, i)]);
        v[k] = s * (r[(k, i)] + r[(i, k)]);
        [s * (r[(k, j)] - r[(j, k)]), v[0], v[1], v[2]]
    }
}

/// Geodesic angle between two rotations in radians, `arccos(clip((tr(R1 R2^T) - 1) / 2, -1, 1))`.
pub fn geodesic_angle(r1: &Matrix3<f64>, r2: &Matrix3<f64>) -> f64 {
    let c = ((r1 * r2.transpose()).trace() - 1.0) / 2.0;
    c.clamp(-1.0, 1.0).acos()
}

/// The canonicalising rotation `S(r)` about the object y axis for a camera-to-object rotation `r`
/// of a symmetric category (bottle, bowl, can): with `t_x = r00 + r22`, `t_y = r02 - r20`,
/// `nu = sqrt(t_x^2 + t_y^2)`, `S = [[t_x/nu, 0, -t_y/nu], [0, 1, 0], [t_y/nu, 0, t_x/nu]]`.
///
/// `None` when `nu` is zero (below 1e-12, or not finite): the x-z block of `r` is then a
/// reflection (`r00 = -r22`, `r02 = r20`; a half turn about the x axis is one such rotation) and
/// no rotation about y makes it canonical. The official code divides by zero there (a NaN
/// target); callers skip such an instance.
pub fn symmetric_canonicaliser(r: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let t_x = r[(0, 0)] + r[(2, 2)];
    let t_y = r[(0, 2)] - r[(2, 0)];
    let nu = (t_x * t_x + t_y * t_y).sqrt();
    if nu < 1e-12 || !nu.is_finite() {
        return None;
    }
    let (c, s) = (t_x / nu, t_y / nu);
    Some(Matrix3::new(c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c))
}

/// `S(r) * r`: the canonical camera-to-object rotation of a symmetric object. Invariant to
/// `r -> R_y(a) * r` (a rotation about the symmetry axis); satisfies `r02 = r20`, `r00 + r22 >= 0`.
/// `None` where [`symmetric_canonicaliser`] is undefined.
pub fn canonicalise_symmetric(r: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    symmetric_canonicaliser(r).map(|s| s * r)
}

/// The unit y axis of the object in the frame of `r` (the second column of the pose rotation).
pub fn y_axis(r: &Matrix3<f64>) -> Vector3<f64> {
    r.column(1).into_owned()
}

/// Projects a near-rotation matrix onto SO(3) with an SVD (`U V^T`, determinant fixed to +1).
pub fn orthonormalise(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Matrix3::identity();
    };
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    u * d * v_t
}
