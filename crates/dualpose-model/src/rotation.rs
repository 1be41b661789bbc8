//! Batched, differentiable conversions between quaternions (w, x, y, z) and rotation matrices.

use burn::prelude::*;

/// `quat2mat` of quaternions `(w, x, y, z)`, `[B, 4]` -> `[B, 3, 3]` (Hamilton convention, as
/// `transforms3d`). Quaternions are normalised by their squared norm (`s = 2 / |q|^2`).
pub fn quaternion_to_matrix(q: Tensor<2>) -> Tensor<3> {
    let [batch, _] = q.dims();
    let w = q.clone().narrow(1, 0, 1);
    let x = q.clone().narrow(1, 1, 1);
    let y = q.clone().narrow(1, 2, 1);
    let z = q.clone().narrow(1, 3, 1);
    let s = (q.powi_scalar(2).sum_dim(1) + 1e-20).recip() * 2.0;
    let (xx, yy, zz) = (
        x.clone() * x.clone(),
        y.clone() * y.clone(),
        z.clone() * z.clone(),
    );
    let (xy, xz, yz) = (
        x.clone() * y.clone(),
        x.clone() * z.clone(),
        y.clone() * z.clone(),
    );
    let (wx, wy, wz) = (w.clone() * x, w.clone() * y, w * z);
    let one = |t: Tensor<2>| t.neg() + 1.0;
    let entries = vec![
        one(s.clone() * (yy.clone() + zz.clone())),
        s.clone() * (xy.clone() - wz.clone()),
        s.clone() * (xz.clone() + wy.clone()),
        s.clone() * (xy + wz),
        one(s.clone() * (xx.clone() + zz)),
        s.clone() * (yz.clone() - wx.clone()),
        s.clone() * (xz - wy),
        s.clone() * (yz + wx),
        one(s * (xx + yy)),
    ];
    Tensor::cat(entries, 1).reshape([batch, 3, 3])
}

/// The quaternion `(w, x, y, z)` of rotation matrices `[B, 3, 3]` -> `[B, 4]`, with the sign
/// convention of the official targets (Shepperd's method as `autolab_core`: `w > 0` when the trace
/// is positive, otherwise the component of the largest diagonal entry is positive). All four
/// candidate formulas are evaluated with clamped square roots and the right one is selected per
/// matrix, so the result is differentiable everywhere.
pub fn matrix_to_quaternion(r: Tensor<3>) -> Tensor<2> {
    let [batch, _, _] = r.dims();
    let flat = r.reshape([batch, 9]);
    let e = |k: usize| flat.clone().narrow(1, k, 1);
    let (r00, r01, r02, r10, r11, r12, r20, r21, r22) =
        (e(0), e(1), e(2), e(3), e(4), e(5), e(6), e(7), e(8));
    let half_inv_sqrt = |t: Tensor<2>| t.clamp_min(1e-12).sqrt().recip() * 0.5;
    let trace = r00.clone() + r11.clone() + r22.clone();

    let t = trace.clone() + 1.0;
    let s = half_inv_sqrt(t.clone());
    let from_trace = Tensor::cat(
        vec![
            t * s.clone(),
            (r21.clone() - r12.clone()) * s.clone(),
            (r02.clone() - r20.clone()) * s.clone(),
            (r10.clone() - r01.clone()) * s,
        ],
        1,
    );
    let t = r00.clone() - r11.clone() - r22.clone() + 1.0;
    let s = half_inv_sqrt(t.clone());
    let from_x = Tensor::cat(
        vec![
            (r21.clone() - r12.clone()) * s.clone(),
            t * s.clone(),
            (r01.clone() + r10.clone()) * s.clone(),
            (r20.clone() + r02.clone()) * s,
        ],
        1,
    );
    let t = r11.clone() - r22.clone() - r00.clone() + 1.0;
    let s = half_inv_sqrt(t.clone());
    let from_y = Tensor::cat(
        vec![
            (r02.clone() - r20.clone()) * s.clone(),
            (r01.clone() + r10.clone()) * s.clone(),
            t * s.clone(),
            (r12.clone() + r21.clone()) * s,
        ],
        1,
    );
    let t = r22.clone() - r00.clone() - r11.clone() + 1.0;
    let s = half_inv_sqrt(t.clone());
    let from_z = Tensor::cat(
        vec![
            (r10 - r01) * s.clone(),
            (r20 + r02) * s.clone(),
            (r12 + r21) * s.clone(),
            t * s,
        ],
        1,
    );

    // i = 0; if r11 > r00 then i = 1; if r22 > r_ii then i = 2.
    let y_over_x = r11.clone().greater(r00.clone());
    let largest = r00.mask_where(y_over_x.clone(), r11);
    let z_wins = r22.greater(largest);
    let y_wins = y_over_x.bool_and(z_wins.clone().bool_not());
    let diagonal = from_x
        .mask_where(y_wins.expand([batch, 4]), from_y)
        .mask_where(z_wins.expand([batch, 4]), from_z);
    diagonal.mask_where(trace.greater_elem(0.0).expand([batch, 4]), from_trace)
}
