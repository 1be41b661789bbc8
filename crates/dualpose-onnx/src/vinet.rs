//! VI-Net's rotation network as a graph, on maps `[B, C, n, n]`: the spherical padding as
//! slices, SPA-SConv as two convolutions and their maximum, the FPN, the V-branch, and the
//! I-branch with the viewpoint chosen in the graph (the largest logits). The resampling of the
//! feature sphere under the chosen viewpoint has no ONNX operator: its three-nearest tables are
//! computed here for every viewpoint bin and stored as constants, which the graph gathers by the
//! chosen bin.

use dualpose_model::vinet::fpn::SphericalFpn;
use dualpose_model::vinet::inplane::{InPlaneBranch, ResampleTable};
use dualpose_model::vinet::layers::{Norm, SpaConv, SpaConvBn};
use dualpose_model::vinet::resnet::{BasicBlock, ResNetEncoder};
use dualpose_model::vinet::viewpoint::{BinClassifier, ViewpointBins, ViewpointBranch};
use dualpose_model::vinet::{VINet, VINetConfig};

use crate::OnnxError;
use crate::graph::{Attr, Dim, Elem, Graph, Value};

/// Builds the graph of `model` into `g`: inputs `dis [B, Cd, n, n]` and `rgb [B, Cr, n, n]`;
/// outputs `rotation [B, 3, 3]` (the network's axis order, as `VINetOutput::rotation`),
/// `azimuth_logits [B, m]`, `colatitude_logits [B, m]`, `viewpoint [B, 3, 3]`,
/// `in_plane [B, 3, 3]` and `bins [B, 2]` (azimuth, colatitude; int64).
pub fn build(g: &mut Graph, model: &VINet, config: &VINetConfig) -> Result<(), OnnxError> {
    let n = config.grid;
    let batch = || Dim::named("batch");
    let map = |c| [batch(), Dim::Fixed(c), Dim::Fixed(n), Dim::Fixed(n)];
    let dis = g.input("dis", Elem::F32, &map(config.dis_channels));
    let rgb = g.input("rgb", Elem::F32, &map(config.rgb_channels));
    let as_map = |value: Value| Map { value, size: n };
    g.scope("backbone");
    let features = fpn(g, "backbone", &model.backbone, &as_map(dis), &as_map(rgb))?;
    g.scope("viewpoint");
    let (azimuth, colatitude) = viewpoint_logits(g, "viewpoint", &model.viewpoint, &features)?;
    let features = features.value;
    let m = config.bins();
    let a_idx = g.op(
        "ArgMax",
        &[&azimuth],
        vec![Attr::Int("axis", 1), Attr::Int("keepdims", 0)],
    );
    let c_idx = g.op(
        "ArgMax",
        &[&colatitude],
        vec![Attr::Int("axis", 1), Attr::Int("keepdims", 0)],
    );
    let m_const = g.int64s("viewpoint.bins_per_axis", &[m as i64], &[]);
    let row = g.mul(&c_idx, &m_const);
    let bin = g.add(&row, &a_idx); // [B]: colatitude * m + azimuth
    let a2 = g.unsqueeze(&a_idx, &[1]);
    let c2 = g.unsqueeze(&c_idx, &[1]);
    let bins = g.concat(&[&a2, &c2], 1);
    g.scope("in_plane");
    let tables = BinTables::new(m);
    let viewpoint = tables.rotations(g, &bin);
    let resampled = tables.resample(g, &features, &bin, m);
    let in_plane = in_plane(g, "in_plane", &model.in_plane, &resampled)?;
    let rotation = g.matmul(&viewpoint, &in_plane);
    let r = [batch(), Dim::Fixed(3), Dim::Fixed(3)];
    g.output(&rotation, "rotation", Elem::F32, &r);
    g.output(
        &azimuth,
        "azimuth_logits",
        Elem::F32,
        &[batch(), Dim::Fixed(m)],
    );
    g.output(
        &colatitude,
        "colatitude_logits",
        Elem::F32,
        &[batch(), Dim::Fixed(m)],
    );
    g.output(&viewpoint, "viewpoint", Elem::F32, &r);
    g.output(&in_plane, "in_plane", Elem::F32, &r);
    g.output(&bins, "bins", Elem::I64, &[batch(), Dim::Fixed(2)]);
    Ok(())
}

/// The resampling tables and viewpoint rotations of every bin of an `m x m` sphere, row
/// `colatitude * m + azimuth`.
struct BinTables {
    /// `[m^2, 3 m^2]`: the three source cells of every cell.
    index: Vec<i32>,
    /// `[m^2, m^2, 3, 1]`.
    weight: Vec<f32>,
    /// `[m^2, 3, 3]`.
    rotation: Vec<f32>,
}

impl BinTables {
    fn new(m: usize) -> Self {
        let (mut index, mut weight, mut rotation) = (Vec::new(), Vec::new(), Vec::new());
        for colatitude in 0..m {
            for azimuth in 0..m {
                let bins = ViewpointBins {
                    azimuth,
                    colatitude,
                };
                let r = bins.rotation(m);
                let table = ResampleTable::new(&r, m);
                index.extend(table.index.iter().map(|&k| k as i32));
                weight.extend_from_slice(&table.weight);
                rotation.extend(r.iter().flatten().map(|&v| v as f32));
            }
        }
        Self {
            index,
            weight,
            rotation,
        }
    }

    /// The viewpoint rotations of the chosen bins `[B]` -> `[B, 3, 3]`.
    fn rotations(&self, g: &mut Graph, bin: &Value) -> Value {
        let count = self.rotation.len() / 9;
        let table = g.constant(
            "in_plane.viewpoint_rotations",
            &self.rotation,
            &[count, 3, 3],
        );
        g.gather(&table, bin, 0)
    }

    /// Features `[B, C, m, m]` resampled under the chosen bins' rotations (official
    /// `three_interpolate`): `out[b, :, u] = sum_i w_i x[b, :, k_i]`.
    fn resample(&self, g: &mut Graph, x: &Value, bin: &Value, m: usize) -> Value {
        let cells = m * m;
        let index = g.int32s("in_plane.resample_index", &self.index, &[cells, 3 * cells]);
        let weight = g.constant(
            "in_plane.resample_weight",
            &self.weight,
            &[cells, cells, 3, 1],
        );
        let picked_index = g.gather(&index, bin, 0); // [B, 3 cells] int32
        let picked_index = g.op("Cast", &[&picked_index], vec![Attr::Int("to", 7)]);
        let picked_index = g.unsqueeze(&picked_index, &[2]); // [B, 3 cells, 1]
        let w = g.gather(&weight, bin, 0); // [B, cells, 3, 1]
        let c = -1;
        let rows = g.transpose(x, &[0, 2, 3, 1]);
        let rows = g.reshape(&rows, &[0, cells as i64, c]); // [B, cells, C]
        let picked = g.op(
            "GatherND",
            &[&rows, &picked_index],
            vec![Attr::Int("batch_dims", 1)],
        ); // [B, 3 cells, C]
        let picked = g.reshape(&picked, &[0, cells as i64, 3, c]);
        let weighted = g.mul(&picked, &w);
        let summed = g.reduce_sum(&weighted, &[2], false); // [B, cells, C]
        let grid = g.reshape(&summed, &[0, m as i64, m as i64, c]);
        g.transpose(&grid, &[0, 3, 1, 2])
    }
}

/// The official spherical padding by one cell ([`dualpose_model::vinet::layers::pad_sphere`]
/// with `m = 1`): above the first row the first row turned half-way in azimuth, below the last
/// row the last one, then the columns wrapped.
fn pad_sphere(g: &mut Graph, x: &Value, rows: usize, cols: usize) -> Value {
    let half = cols / 2;
    let mut cap = |start: usize| {
        let band = g.narrow(x, 2, start, start + 1);
        let far = g.narrow(&band, 3, half, cols);
        let near = g.narrow(&band, 3, 0, half);
        g.concat(&[&far, &near], 3)
    };
    let north = cap(0);
    let south = cap(rows - 1);
    let tall = g.concat(&[&north, x, &south], 2);
    let west = g.narrow(&tall, 3, cols - 1, cols);
    let east = g.narrow(&tall, 3, 0, 1);
    g.concat(&[&west, &tall, &east], 3)
}

/// A node that keeps the map size it was given, for the padding's slices.
#[derive(Clone)]
struct Map {
    value: Value,
    size: usize,
}

fn spa_conv(g: &mut Graph, name: &str, conv: &SpaConv, x: &Map) -> Result<Map, OnnxError> {
    let padded = pad_sphere(g, &x.value, x.size, x.size);
    let plain = g.conv2d(&format!("{name}.conv"), &padded, &conv.conv, 0)?;
    let upside_down = g.flip(&padded, 2);
    let flipped = g.conv2d(&format!("{name}.conv"), &upside_down, &conv.conv, 0)?;
    let flipped = g.flip(&flipped, 2);
    let [stride, _] = conv.conv.stride;
    Ok(Map {
        value: g.max(&[&plain, &flipped]),
        size: x.size / stride,
    })
}

fn norm(g: &mut Graph, name: &str, norm: &Norm, x: &Value) -> Result<Value, OnnxError> {
    g.batch_norm(&format!("{name}.bn"), x, &norm.bn)
}

fn spa_conv_bn_linear(g: &mut Graph, name: &str, b: &SpaConvBn, x: &Map) -> Result<Map, OnnxError> {
    let y = spa_conv(g, &format!("{name}.conv"), &b.conv, x)?;
    Ok(Map {
        value: norm(g, &format!("{name}.norm"), &b.norm, &y.value)?,
        size: y.size,
    })
}

fn spa_conv_bn(g: &mut Graph, name: &str, b: &SpaConvBn, x: &Map) -> Result<Map, OnnxError> {
    let y = spa_conv_bn_linear(g, name, b, x)?;
    Ok(Map {
        value: g.relu(&y.value),
        size: y.size,
    })
}

fn basic_block(g: &mut Graph, name: &str, b: &BasicBlock, x: &Map) -> Result<Map, OnnxError> {
    let y = spa_conv(g, &format!("{name}.conv1"), &b.conv1, x)?;
    let y1 = norm(g, &format!("{name}.norm1"), &b.norm1, &y.value)?;
    let y1 = Map {
        value: g.relu(&y1),
        size: y.size,
    };
    let y2 = spa_conv(g, &format!("{name}.conv2"), &b.conv2, &y1)?;
    let y2 = norm(g, &format!("{name}.norm2"), &b.norm2, &y2.value)?;
    let residual = match &b.shortcut {
        Some(s) => {
            let c = g.conv2d(&format!("{name}.shortcut.conv"), &x.value, &s.conv, 0)?;
            norm(g, &format!("{name}.shortcut.norm"), &s.norm, &c)?
        }
        None => x.value.clone(),
    };
    let sum = g.add(&y2, &residual);
    Ok(Map {
        value: g.relu(&sum),
        size: y1.size,
    })
}

/// The encoder of one map -> (fine, middle, coarse).
fn encoder(g: &mut Graph, name: &str, e: &ResNetEncoder, x: &Map) -> Result<[Map; 3], OnnxError> {
    let stem = spa_conv(g, &format!("{name}.stem"), &e.stem, x)?;
    let stem_norm = norm(g, &format!("{name}.stem_norm"), &e.stem_norm, &stem.value)?;
    let relu = g.relu(&stem_norm);
    let padded = pad_sphere(g, &relu, stem.size, stem.size);
    let pooled = g.op(
        "MaxPool",
        &[&padded],
        vec![
            Attr::Ints("kernel_shape", vec![3, 3]),
            Attr::Ints("strides", vec![2, 2]),
        ],
    );
    let mut x = Map {
        value: pooled,
        size: stem.size / 2,
    };
    let mut outputs = Vec::new();
    for (i, layer) in e.layers.iter().enumerate() {
        for (j, block) in layer.iter().enumerate() {
            x = basic_block(g, &format!("{name}.layers.{i}.{j}"), block, &x)?;
        }
        outputs.push(x.clone());
    }
    let coarse = outputs
        .pop()
        .ok_or(OnnxError::Model("an encoder without layers".into()))?;
    let mut outputs = outputs.into_iter();
    let (Some(fine), Some(middle)) = (outputs.next(), outputs.next()) else {
        return Err(OnnxError::Model(
            "an encoder with fewer than four layers".into(),
        ));
    };
    Ok([fine, middle, coarse])
}

/// Aligned-corner bilinear upsampling by 2 as the two interpolation products.
fn upsample2(g: &mut Graph, x: &Map) -> Map {
    let n = x.size;
    let matrix = dualpose_model::vinet::fpn::interpolation_values(n);
    let rows = g.constant(&format!("upsample.{n}.rows"), &matrix, &[2 * n, n]);
    let transposed: Vec<f32> = (0..n * 2 * n)
        .map(|k| matrix[(k % (2 * n)) * n + k / (2 * n)])
        .collect();
    let cols = g.constant(&format!("upsample.{n}.cols"), &transposed, &[n, 2 * n]);
    let right = g.matmul(&x.value, &cols);
    Map {
        value: g.matmul(&rows, &right),
        size: 2 * n,
    }
}

/// The spherical FPN: both encoders, the fusions at three scales and the top-down pyramid.
fn fpn(
    g: &mut Graph,
    name: &str,
    f: &SphericalFpn,
    dis: &Map,
    rgb: &Map,
) -> Result<Map, OnnxError> {
    let [d_fine, d_middle, d_coarse] = encoder(g, &format!("{name}.distance"), &f.distance, dis)?;
    let [c_fine, c_middle, c_coarse] = encoder(g, &format!("{name}.colour"), &f.colour, rgb)?;
    let fuse = |g: &mut Graph, field: &str, block: &SpaConvBn, d: Map, c: Map| {
        let both = Map {
            value: g.concat(&[&d.value, &c.value], 1),
            size: d.size,
        };
        spa_conv_bn(g, &format!("{name}.{field}"), block, &both)
    };
    let fine = fuse(g, "fuse_fine", &f.fuse_fine, d_fine, c_fine)?;
    let middle = fuse(g, "fuse_middle", &f.fuse_middle, d_middle, c_middle)?;
    let coarse = fuse(g, "fuse_coarse", &f.fuse_coarse, d_coarse, c_coarse)?;
    let p = &f.pyramid;
    let lateral = spa_conv_bn_linear(
        g,
        &format!("{name}.pyramid.lateral_middle"),
        &p.lateral_middle,
        &middle,
    )?;
    let up = upsample2(g, &coarse);
    let sum = g.add(&lateral.value, &up.value);
    let middle = Map {
        value: g.relu(&sum),
        size: lateral.size,
    };
    let lateral = spa_conv_bn_linear(
        g,
        &format!("{name}.pyramid.lateral_fine"),
        &p.lateral_fine,
        &fine,
    )?;
    let up = upsample2(g, &middle);
    let sum = g.add(&lateral.value, &up.value);
    let fine = Map {
        value: g.relu(&sum),
        size: lateral.size,
    };
    spa_conv_bn(g, &format!("{name}.pyramid.output"), &p.output, &fine)
}

fn viewpoint_logits(
    g: &mut Graph,
    name: &str,
    v: &ViewpointBranch,
    x: &Map,
) -> Result<(Value, Value), OnnxError> {
    let mut y = x.value.clone();
    for (i, (conv, n)) in v.embed.iter().zip(&v.embed_norms).enumerate() {
        let c = g.conv2d(&format!("{name}.embed.{i}"), &y, conv, 0)?;
        let b = norm(g, &format!("{name}.embed_norms.{i}"), n, &c)?;
        y = g.relu(&b);
    }
    let over_rows = g.reduce_max(&y, &[2], false); // [B, E, cols]
    let over_cols = g.reduce_max(&y, &[3], false); // [B, E, rows]
    Ok((
        classifier(g, &format!("{name}.azimuth"), &v.azimuth, &over_rows)?,
        classifier(g, &format!("{name}.colatitude"), &v.colatitude, &over_cols)?,
    ))
}

fn classifier(g: &mut Graph, name: &str, c: &BinClassifier, x: &Value) -> Result<Value, OnnxError> {
    let mut y = x.clone();
    for (i, (conv, n)) in c.hidden.iter().zip(&c.norms).enumerate() {
        let h = g.conv1d(&format!("{name}.hidden.{i}"), &y, conv)?;
        let b = norm(g, &format!("{name}.norms.{i}"), n, &h)?;
        y = g.relu(&b);
    }
    let out = g.conv1d(&format!("{name}.output"), &y, &c.output)?; // [B, 1, bins]
    let axes = g.ints(&[1]);
    Ok(g.op("Squeeze", &[&out, &axes], vec![]))
}

fn in_plane(
    g: &mut Graph,
    name: &str,
    branch: &InPlaneBranch,
    x: &Value,
) -> Result<Value, OnnxError> {
    let last = branch.convs.len().saturating_sub(1);
    let mut y = x.clone();
    for (i, (conv, n)) in branch.convs.iter().zip(&branch.conv_norms).enumerate() {
        let pads = if i == last { 0 } else { 1 };
        let c = g.conv2d(&format!("{name}.convs.{i}"), &y, conv, pads)?;
        let b = norm(g, &format!("{name}.conv_norms.{i}"), n, &c)?;
        y = g.relu(&b);
    }
    let mut v = g.op("Flatten", &[&y], vec![Attr::Int("axis", 1)]);
    for (i, (linear, n)) in branch.hidden.iter().zip(&branch.hidden_norms).enumerate() {
        let h = g.linear(&format!("{name}.hidden.{i}"), &v, linear)?;
        let b = norm(g, &format!("{name}.hidden_norms.{i}"), n, &h)?;
        v = g.relu(&b);
    }
    let r6d = g.linear(&format!("{name}.output"), &v, &branch.output)?;
    Ok(ortho6d_to_matrix(g, &r6d))
}

/// The official `Ortho6d2Mat`: `[B, 6]` -> `[B, 3, 3]` with columns `(x, y, z)`.
fn ortho6d_to_matrix(g: &mut Graph, r6d: &Value) -> Value {
    let normalise = |g: &mut Graph, v: &Value| {
        let squares = g.mul(v, v);
        let sum = g.reduce_sum(&squares, &[1], true);
        let norm = g.op("Sqrt", &[&sum], vec![]);
        let floor = g.scalar(1e-8);
        let norm = g.max(&[&norm, &floor]);
        g.div(v, &norm)
    };
    let a = g.narrow(r6d, 1, 0, 3);
    let b = g.narrow(r6d, 1, 3, 6);
    let y = normalise(g, &b);
    let ay = cross(g, &a, &y);
    let z = normalise(g, &ay);
    let x = cross(g, &y, &z);
    let columns: Vec<Value> = [x, y, z].iter().map(|c| g.unsqueeze(c, &[2])).collect();
    g.concat(&columns.iter().collect::<Vec<_>>(), 2)
}

/// The cross product of rows `[B, 3]`.
fn cross(g: &mut Graph, a: &Value, b: &Value) -> Value {
    let yzx = g.int64s("cross.yzx", &[1, 2, 0], &[3]);
    let zxy = g.int64s("cross.zxy", &[2, 0, 1], &[3]);
    let a1 = g.gather(a, &yzx, 1);
    let b2 = g.gather(b, &zxy, 1);
    let a2 = g.gather(a, &zxy, 1);
    let b1 = g.gather(b, &yzx, 1);
    let left = g.mul(&a1, &b2);
    let right = g.mul(&a2, &b1);
    g.sub(&left, &right)
}
