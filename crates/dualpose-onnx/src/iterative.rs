//! DualPoseNet (Iterative)'s second stage, the residual refiner, as a graph: one iteration's
//! residual from the points in the estimated object frame and the first stage's feature. The
//! iterations themselves (moving the points into the current estimate's frame, composing the
//! residual) stay outside the graph, as `dualpose_model::iterative::refine_pose` runs them.

use dualpose_model::iterative::ResidualRefiner;

use crate::OnnxError;
use crate::graph::{Dim, Elem, Graph, Value};

/// Builds the graph of `refiner` into `g`: inputs `points [B, N, 3]` (the observed points in
/// the estimate's object frame, divided by the box diagonal) and `feature [B, D]`; outputs
/// `delta_rotation [B, 3, 3]` and `delta_translation [B, 3]` (in units of the diagonal).
pub fn build(g: &mut Graph, refiner: &ResidualRefiner) -> Result<(), OnnxError> {
    let batch = || Dim::named("batch");
    let d = refiner.feature.weight.dims()[0];
    let points = g.input(
        "points",
        Elem::F32,
        &[batch(), Dim::named("points"), Dim::Fixed(3)],
    );
    let feature = g.input("feature", Elem::F32, &[batch(), Dim::Fixed(d)]);
    g.scope("points");
    let mut h = points;
    for (i, layer) in refiner.point.iter().enumerate() {
        let y = g.linear(&format!("point.{i}"), &h, layer)?;
        h = g.relu(&y);
    }
    let pooled = g.reduce_max(&h, &[1], false); // [B, W]
    g.scope("head");
    let f = g.linear("feature", &feature, &refiner.feature)?;
    let f = g.relu(&f);
    let mut z = g.concat(&[&pooled, &f], 1);
    for (i, layer) in refiner.head.iter().enumerate() {
        let y = g.linear(&format!("head.{i}"), &z, layer)?;
        z = g.relu(&y);
    }
    let offset = g.linear("rotation", &z, &refiner.rotation)?;
    let identity = g.constant("rotation.identity", &[1.0, 0.0, 0.0, 0.0], &[1, 4]);
    let q = g.add(&offset, &identity);
    let rotation = quaternion_to_matrix(g, &q);
    let translation = g.linear("translation", &z, &refiner.translation)?;
    g.output(
        &rotation,
        "delta_rotation",
        Elem::F32,
        &[batch(), Dim::Fixed(3), Dim::Fixed(3)],
    );
    g.output_rows(&translation, "delta_translation", 3);
    Ok(())
}

/// `dualpose_model::rotation::quaternion_to_matrix` on `[B, 4]` (w, x, y, z), not necessarily
/// unit: `s = 2 / (|q|^2 + 1e-20)` -> `[B, 3, 3]`.
fn quaternion_to_matrix(g: &mut Graph, q: &Value) -> Value {
    let part = |g: &mut Graph, i: usize| g.narrow(q, 1, i, i + 1);
    let (w, x, y, z) = (part(g, 0), part(g, 1), part(g, 2), part(g, 3));
    let squares = g.mul(q, q);
    let norm = g.reduce_sum(&squares, &[1], true);
    let tiny = g.scalar(1e-20);
    let norm = g.add(&norm, &tiny);
    let two = g.scalar(2.0);
    let s = g.div(&two, &norm);
    let mut product = |a: &Value, b: &Value| g.mul(a, b);
    let (xx, yy, zz) = (product(&x, &x), product(&y, &y), product(&z, &z));
    let (xy, xz, yz) = (product(&x, &y), product(&x, &z), product(&y, &z));
    let (wx, wy, wz) = (product(&w, &x), product(&w, &y), product(&w, &z));
    let one = g.scalar(1.0);
    let scaled = |g: &mut Graph, a: &Value, b: &Value, op: &str| {
        let inner = g.op(op, &[a, b], vec![]);
        g.mul(&s, &inner)
    };
    let diagonal = |g: &mut Graph, v: Value| g.sub(&one, &v);
    let e00 = scaled(g, &yy, &zz, "Add");
    let e00 = diagonal(g, e00);
    let e01 = scaled(g, &xy, &wz, "Sub");
    let e02 = scaled(g, &xz, &wy, "Add");
    let e10 = scaled(g, &xy, &wz, "Add");
    let e11 = scaled(g, &xx, &zz, "Add");
    let e11 = diagonal(g, e11);
    let e12 = scaled(g, &yz, &wx, "Sub");
    let e20 = scaled(g, &xz, &wy, "Sub");
    let e21 = scaled(g, &yz, &wx, "Add");
    let e22 = scaled(g, &xx, &yy, "Add");
    let e22 = diagonal(g, e22);
    let entries = g.concat(&[&e00, &e01, &e02, &e10, &e11, &e12, &e20, &e21, &e22], 1);
    g.reshape(&entries, &[-1, 3, 3])
}
