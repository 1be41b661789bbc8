//! Batched, differentiable quaternion to rotation matrix.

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
