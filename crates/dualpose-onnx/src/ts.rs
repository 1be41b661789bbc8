//! VI-Net's translation-and-size network (PointNet++ MSG) as a graph. Farthest-point sampling,
//! the ball query and the three nearest neighbours are index searches with no ONNX operator
//! (the official code runs them as custom CUDA kernels): they stay on the host, as
//! `TsInput::new` computes them, and enter the graph as inputs (the rows each level gathers,
//! with the neighbours' offsets and the interpolation weights). Everything with weights runs
//! in the graph.

use dualpose_model::vinet::pointnet::modules::{PointHead, SharedMlp};
use dualpose_model::vinet::pointnet::{TsNet, TsNetConfig};

use crate::OnnxError;
use crate::graph::{Dim, Elem, Graph, Value};

/// The names of the grouping inputs of level `level`, ball `scale`: (rows, offsets).
pub fn grouping_names(level: usize, scale: usize) -> (String, String) {
    (
        format!("grouping.{level}.{scale}.rows"),
        format!("grouping.{level}.{scale}.offsets"),
    )
}

/// The names of the inputs of propagation module `level`: (rows, weights).
pub fn propagation_names(level: usize) -> (String, String) {
    (
        format!("propagation.{level}.rows"),
        format!("propagation.{level}.weights"),
    )
}

/// Builds the graph of `model` into `g`. Inputs (the fields of `TsInput`, rows instance-major
/// over the batch): `points [B, N, 3]`, `features [B N, 6]`, `classes [B]` (int64), per level
/// `l` and ball `s` `grouping.l.s.rows [B P S]` (int64) and `grouping.l.s.offsets [B P S, 3]`,
/// per propagation module `propagation.l.rows [3 B N_l]` (int64) and
/// `propagation.l.weights [B N_l, 3, 1]`. Outputs `translation [B, 3]` (relative to the
/// points' mean) and `size [B, 3]`.
pub fn build(g: &mut Graph, model: &TsNet, config: &TsNetConfig) -> Result<(), OnnxError> {
    let batch = || Dim::named("batch");
    let points = g.input(
        "points",
        Elem::F32,
        &[batch(), Dim::named("points"), Dim::Fixed(3)],
    );
    let features = g.input("features", Elem::F32, &[Dim::named("rows"), Dim::Fixed(6)]);
    let classes = g.input("classes", Elem::I64, &[batch()]);
    let per_point = point_features(g, model, config, features)?;
    let shape = g.op("Shape", &[&points], vec![]);
    let offsets = head(g, "translation", &model.translation, &per_point)?;
    let offsets = g.op("Reshape", &[&offsets, &shape], vec![]); // [B, N, 3]
    let moved = g.add(&offsets, &points);
    let translation = g.reduce_mean(&moved, &[1], false);
    let k = model.classes as i64;
    let sizes = head(g, "size", &model.size, &per_point)?;
    let leading = g.narrow(&shape, 0, 0, 2);
    let tail = g.ints(&[k, 3]);
    let size_shape = g.concat(&[&leading, &tail], 0);
    let sizes = g.op("Reshape", &[&sizes, &size_shape], vec![]); // [B, N, K, 3]
    let sizes = g.reduce_mean(&sizes, &[1], false); // [B, K, 3]
    let class = g.unsqueeze(&classes, &[1]);
    let size = g.op(
        "GatherND",
        &[&sizes, &class],
        vec![crate::graph::Attr::Int("batch_dims", 1)],
    );
    g.output_rows(&translation, "translation", 3);
    g.output_rows(&size, "size", 3);
    Ok(())
}

/// The per-point features the heads read: the set-abstraction levels up, then the feature
/// propagation back down, each level's neighbourhoods graph inputs.
fn point_features(
    g: &mut Graph,
    model: &TsNet,
    config: &TsNetConfig,
    features: Value,
) -> Result<Value, OnnxError> {
    let mut levels = vec![features];
    for (l, sa) in model.abstraction.iter().enumerate() {
        let below = levels[l].clone();
        let mut pooled = Vec::new();
        for (s, mlp) in sa.scales.iter().enumerate() {
            let (rows_name, offsets_name) = grouping_names(l, s);
            let grouped = || Dim::named(format!("grouped_{l}_{s}"));
            let group_rows = g.input(&rows_name, Elem::I64, &[grouped()]);
            let offsets = g.input(&offsets_name, Elem::F32, &[grouped(), Dim::Fixed(3)]);
            let neighbours = g.gather(&below, &group_rows, 0);
            let x = g.concat(&[&offsets, &neighbours], 1);
            let x = shared_mlp(g, &format!("abstraction.{l}.scales.{s}"), mlp, &x)?;
            let samples = config.samples[s] as i64;
            let x = g.reshape(&x, &[-1, samples, mlp_width(mlp)?]);
            pooled.push(g.reduce_max(&x, &[1], false));
        }
        let refs: Vec<&Value> = pooled.iter().collect();
        levels.push(g.concat(&refs, 1));
    }
    let mut above = levels.pop().ok_or(OnnxError::Model("no levels".into()))?;
    for (l, fp) in model.propagation.iter().enumerate().rev() {
        let (rows_name, weights_name) = propagation_names(l);
        let p_rows = g.input(
            &rows_name,
            Elem::I64,
            &[Dim::named(format!("interpolated_{l}"))],
        );
        let below_rows = Dim::named(format!("level_rows_{l}"));
        let weights = g.input(
            &weights_name,
            Elem::F32,
            &[below_rows, Dim::Fixed(3), Dim::Fixed(1)],
        );
        let c = fp_input_width(model, config, l);
        let picked = g.gather(&above, &p_rows, 0);
        let picked = g.reshape(&picked, &[-1, 3, c as i64]);
        let weighted = g.mul(&picked, &weights);
        let interpolated = g.reduce_sum(&weighted, &[1], false);
        let x = g.concat(&[&interpolated, &levels[l]], 1);
        above = shared_mlp(g, &format!("propagation.{l}.mlp"), &fp.mlp, &x)?;
    }
    Ok(above)
}

/// The channels of level `l + 1`'s features as propagation module `l` receives them: the top
/// level's own, or module `l + 1`'s output.
fn fp_input_width(model: &TsNet, config: &TsNetConfig, l: usize) -> usize {
    if l + 1 == model.propagation.len() {
        config.level_channels()[l + 1]
    } else {
        config.propagation[l + 1].last().copied().unwrap_or(0)
    }
}

fn mlp_width(mlp: &SharedMlp) -> Result<i64, OnnxError> {
    let last = mlp
        .layers
        .last()
        .ok_or(OnnxError::Model("an empty shared MLP".into()))?;
    Ok(last.linear.weight.dims()[1] as i64)
}

fn shared_mlp(g: &mut Graph, name: &str, mlp: &SharedMlp, x: &Value) -> Result<Value, OnnxError> {
    let mut y = x.clone();
    for (i, layer) in mlp.layers.iter().enumerate() {
        let h = g.linear(&format!("{name}.layers.{i}.linear"), &y, &layer.linear)?;
        let b = g.batch_norm(&format!("{name}.layers.{i}.norm.bn"), &h, &layer.norm.bn)?;
        y = g.relu(&b);
    }
    Ok(y)
}

/// A per-point head at inference (no dropout).
fn head(g: &mut Graph, name: &str, h: &PointHead, x: &Value) -> Result<Value, OnnxError> {
    let mut y = x.clone();
    for (i, (linear, norm)) in h.hidden.iter().zip(&h.norms).enumerate() {
        let z = g.linear(&format!("{name}.hidden.{i}"), &y, linear)?;
        let b = g.batch_norm(&format!("{name}.norms.{i}.bn"), &z, &norm.bn)?;
        y = g.relu(&b);
    }
    g.linear(&format!("{name}.output"), &y, &h.output)
}
