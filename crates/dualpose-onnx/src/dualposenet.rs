//! DualPoseNet as a graph: the spherical convolutions as products with their constant transform
//! tables, the pooling, the aggregation and both decoders, on batch-major maps `[B, n, n, C]`
//! (the loaders' layout; the official flatten order per instance).

use dualpose_model::config::{EncoderVariant, FusionReduce};
use dualpose_model::{DualPoseNet, DualPoseNetConfig};
use dualpose_sphere::tables::{self, DenseTables, SeparatedTables};
use dualpose_sphere::{SphericalConv, TransformKind, WeightedAveragePool};

use crate::OnnxError;
use crate::graph::{Dim, Elem, Graph, Value};

/// The graph's inputs and outputs, by name (what [`build`] declares).
pub const INPUTS: [&str; 3] = ["dis", "rgb", "points"];
/// Outputs: the explicit decoder's, the feature f and (with the implicit decoder) the canonical
/// coordinates.
pub const OUTPUTS: [&str; 5] = ["quaternion", "translation", "size", "feature", "canonical"];

/// Builds the graph of `model` (configured by `config`) into `g`: inputs `dis [B, n, n, Cp]`,
/// `rgb [B, n, n, Cx]` and, with the implicit decoder, `points [B, N, 3]`; outputs
/// `quaternion [B, 4]`, `translation [B, 3]`, `size [B, 3]`, `feature [B, D]` and
/// `canonical [B, N, 3]`.
pub fn build(
    g: &mut Graph,
    model: &DualPoseNet,
    config: &DualPoseNetConfig,
) -> Result<(), OnnxError> {
    let n = config.grid;
    let batch = || Dim::named("batch");
    let maps = |c: usize| [batch(), Dim::Fixed(n), Dim::Fixed(n), Dim::Fixed(c)];
    let dis = g.input("dis", Elem::F32, &maps(config.p_channels));
    let rgb = g.input("rgb", Elem::F32, &maps(config.x_channels));
    g.scope("spherical");
    let taps = encoder_taps(g, model, config, dis, rgb)?;
    g.scope("aggregation");
    let feature = aggregate(g, model, config, &taps)?;
    g.scope("explicit");
    let d = config.feature_dim();
    let slope = config.leaky_slope;
    let explicit = &model.explicit;
    let v = head(g, "explicit.rotation", &explicit.rotation, &feature, slope)?;
    let quaternion = unit_rows(g, &v, 1e-10);
    let translation = head(
        g,
        "explicit.translation",
        &explicit.translation,
        &feature,
        slope,
    )?;
    let size = head(g, "explicit.size", &explicit.size, &feature, slope)?;
    g.output_rows(&quaternion, "quaternion", 4);
    g.output_rows(&translation, "translation", 3);
    g.output_rows(&size, "size", 3);
    g.output_rows(&feature, "feature", d);
    if let Some(implicit) = &model.implicit {
        g.scope("implicit");
        implicit_decoder(g, implicit, &feature, slope)?;
    }
    Ok(())
}

/// The implicit decoder on the input `points [B, N, 3]` and f: the output `canonical`.
fn implicit_decoder(
    g: &mut Graph,
    implicit: &dualpose_model::decoder::ImplicitDecoder,
    feature: &Value,
    slope: f64,
) -> Result<(), OnnxError> {
    let points_dims = [Dim::named("batch"), Dim::named("points"), Dim::Fixed(3)];
    let points = g.input("points", Elem::F32, &points_dims);
    let wp = g.linear("implicit.first_point", &points, &implicit.first_point)?;
    let wf = g.linear("implicit.first_feature", feature, &implicit.first_feature)?;
    let wf = g.unsqueeze(&wf, &[1]);
    let sum = g.add(&wp, &wf);
    let mut h = g.leaky_relu(&sum, slope);
    for (i, layer) in implicit.hidden.iter().enumerate() {
        let y = g.linear(&format!("implicit.hidden.{i}"), &h, layer)?;
        h = g.leaky_relu(&y, slope);
    }
    let canonical = g.linear("implicit.output", &h, &implicit.output)?;
    g.output(&canonical, "canonical", Elem::F32, &points_dims);
    Ok(())
}

/// `v / (|v| + eps)` per row of `[B, k]`.
pub(crate) fn unit_rows(g: &mut Graph, v: &Value, eps: f32) -> Value {
    let squares = g.mul(v, v);
    let sum = g.reduce_sum(&squares, &[1], true);
    let norm = g.op("Sqrt", &[&sum], vec![]);
    let eps = g.scalar(eps);
    let norm = g.add(&norm, &eps);
    g.div(v, &norm)
}

/// An explicit head: hidden FCs with leaky ReLU, then the linear output.
fn head(
    g: &mut Graph,
    name: &str,
    head: &dualpose_model::decoder::ExplicitHead,
    f: &Value,
    slope: f64,
) -> Result<Value, OnnxError> {
    let mut h = f.clone();
    for (i, layer) in head.hidden.iter().enumerate() {
        let y = g.linear(&format!("{name}.hidden.{i}"), &h, layer)?;
        h = g.leaky_relu(&y, slope);
    }
    g.linear(&format!("{name}.output"), &h, &head.output)
}

/// The encoder's stages on batch-major maps; returns the tapped maps `[B, g, g, C]`.
fn encoder_taps(
    g: &mut Graph,
    model: &DualPoseNet,
    config: &DualPoseNetConfig,
    dis: Value,
    rgb: Value,
) -> Result<Vec<Value>, OnnxError> {
    let early = config.encoder == EncoderVariant::EarlyFusion;
    let late = config.encoder == EncoderVariant::LateFusion;
    let (mut p, mut x) = if early {
        (g.concat(&[&dis, &rgb], 3), rgb)
    } else {
        (dis, rgb)
    };
    let mut taps = Vec::new();
    for (i, stage) in model.encoder.stages.iter().enumerate() {
        let name = format!("encoder.stages.{i}");
        if let Some(fusion) = &stage.fusion {
            let both = g.concat(&[&p, &x], 3);
            let fused = spherical_conv(g, &format!("{name}.fusion"), fusion, &both)?;
            p = g.concat(&[&p, &fused], 3);
            x = g.concat(&[&x, &fused], 3);
            taps.push(fused);
            continue;
        }
        if let Some(block) = &stage.p {
            p = spherical_conv(g, &format!("{name}.p"), block, &p)?;
        }
        if let Some(block) = &stage.x {
            x = spherical_conv(g, &format!("{name}.x"), block, &x)?;
        }
        if stage.tap {
            taps.push(if late {
                g.concat(&[&p, &x], 3)
            } else {
                p.clone()
            });
        }
        if let Some(pool) = &stage.pool {
            p = weighted_average_pool(g, &format!("{name}.pool"), pool, &p);
            if !early {
                x = weighted_average_pool(g, &format!("{name}.pool"), pool, &x);
            }
        }
    }
    Ok(taps)
}

/// The multi-scale aggregation: one FC per tap (leaky ReLU), the reduction, then `fc1`, ...
fn aggregate(
    g: &mut Graph,
    model: &DualPoseNet,
    config: &DualPoseNetConfig,
    taps: &[Value],
) -> Result<Value, OnnxError> {
    let slope = config.leaky_slope;
    let mut branches = Vec::with_capacity(taps.len());
    for (i, (tap, fc)) in taps.iter().zip(&model.encoder.aggregation).enumerate() {
        let flat = g.op("Flatten", &[tap], vec![crate::graph::Attr::Int("axis", 1)]);
        let y = g.linear(&format!("encoder.aggregation.{i}"), &flat, fc)?;
        branches.push(g.leaky_relu(&y, slope));
    }
    let refs: Vec<&Value> = branches.iter().collect();
    let mut f = match config.reduce {
        FusionReduce::Max => g.max(&refs),
        FusionReduce::Avg => {
            let sum = g.op("Sum", &refs, vec![]);
            let count = g.scalar(branches.len() as f32);
            g.div(&sum, &count)
        }
        FusionReduce::Cat => g.concat(&refs, 1),
    };
    for (i, fc) in model.encoder.fc.iter().enumerate() {
        let y = g.linear(&format!("encoder.fc.{i}"), &f, fc)?;
        f = g.leaky_relu(&y, slope);
    }
    Ok(f)
}

/// One SCONV block on `[B, n, n, C_in]`: analysis, per-degree mixing, synthesis, bias, PReLU.
fn spherical_conv(
    g: &mut Graph,
    name: &str,
    conv: &SphericalConv,
    x: &Value,
) -> Result<Value, OnnxError> {
    let kernel = conv.degree_kernels(); // [L, C_in, C_out]
    let y = match conv.transform().kind() {
        TransformKind::Dense => dense_linear(g, name, conv.grid(), kernel, x)?,
        _ => separated_linear(g, name, conv.grid(), kernel, x)?,
    };
    let bias = g.weight(&format!("{name}.bias"), conv.bias.val())?;
    let y = g.add(&y, &bias);
    Ok(match &conv.prelu {
        Some(prelu) => {
            let slope = g.weight(&format!("{name}.prelu.alpha"), prelu.alpha.val())?;
            g.op("PRelu", &[&y, &slope], vec![])
        }
        None => y,
    })
}

fn table_error(e: dualpose_sphere::SphereError) -> OnnxError {
    OnnxError::Model(e.to_string())
}

/// The linear part with the dense transform on grid `n`, `kernel` the per-degree kernels
/// `[L, C_in, C_out]`: `S^T (K_l (A^T x))`, the kernel of each
/// coefficient's degree expanded to one `[C_in, C_out]` matrix per coefficient.
fn dense_linear(
    g: &mut Graph,
    name: &str,
    n: usize,
    kernel: burn::tensor::Tensor<3>,
    x: &Value,
) -> Result<Value, OnnxError> {
    let [bandwidth, c_in, c_out] = kernel.dims();
    let t = DenseTables::new(n).map_err(table_error)?;
    let k_count = bandwidth * bandwidth;
    let kernel = crate::graph::host_values(kernel)?;
    let per_block = c_in * c_out;
    let per_coefficient: Vec<f32> = (0..k_count)
        .map(|k| tables::degree_order(k).0)
        .flat_map(|l| kernel[l * per_block..(l + 1) * per_block].iter().copied())
        .collect();
    let analysis = g.constant_f64(
        &format!("sphere.{n}.analysis_t"),
        &t.analysis_t,
        &[k_count, n * n],
    );
    let synthesis = g.constant_f64(
        &format!("sphere.{n}.synthesis_t"),
        &t.synthesis_t,
        &[n * n, k_count],
    );
    let mix = g.constant(
        &format!("{name}.coefficient_kernels"),
        &per_coefficient,
        &[k_count, c_in, c_out],
    );
    let (n_i, c_in_i, c_out_i) = (n as i64, c_in as i64, c_out as i64);
    let flat = g.reshape(x, &[0, n_i * n_i, c_in_i]); // [B, n^2, C_in]
    let spectrum = g.matmul(&analysis, &flat); // [B, L^2, C_in]
    let by_coefficient = g.transpose(&spectrum, &[1, 0, 2]); // [L^2, B, C_in]
    let mixed = g.matmul(&by_coefficient, &mix); // [L^2, B, C_out]
    let mixed = g.transpose(&mixed, &[1, 0, 2]); // [B, L^2, C_out]
    let maps = g.matmul(&synthesis, &mixed); // [B, n^2, C_out]
    Ok(g.reshape(&maps, &[0, n_i, n_i, c_out_i]))
}

/// The linear part with the separated transform on grid `n` (`kernel` as [`dense_linear`]'s): the longitude DFT and the per-order Legendre
/// products each way, the coefficients regrouped by degree for the mixing.
fn separated_linear(
    g: &mut Graph,
    name: &str,
    n: usize,
    kernel: burn::tensor::Tensor<3>,
    x: &Value,
) -> Result<Value, OnnxError> {
    let [bandwidth, c_in, c_out] = kernel.dims();
    let t = SeparatedTables::new(n).map_err(table_error)?;
    let modes = t.modes();
    let p = format!("sphere.{n}");
    let dft_t = g.constant_f64(&format!("{p}.dft_t"), &t.dft_t, &[modes, n]);
    let dft = g.constant_f64(&format!("{p}.dft"), &t.dft, &[n, modes]);
    let analysis_shape = [modes, bandwidth, n];
    let analysis = g.constant_f64(
        &format!("{p}.legendre_analysis"),
        &t.legendre_analysis,
        &analysis_shape,
    );
    let synthesis_shape = [modes, n, bandwidth];
    let synthesis = g.constant_f64(
        &format!("{p}.legendre_synthesis"),
        &t.legendre_synthesis,
        &synthesis_shape,
    );
    let mix = g.weight(&format!("{name}.degree_kernels"), kernel)?;
    let (n_i, l_i, r_i) = (n as i64, bandwidth as i64, modes as i64);
    let (c_in_i, c_out_i) = (c_in as i64, c_out as i64);
    let rows = g.reshape(x, &[0, n_i, n_i * c_in_i]); // [B, n_lon, n_colat*C_in]
    let y1 = g.matmul(&dft_t, &rows); // [B, R, n_colat*C_in]
    let y1 = g.reshape(&y1, &[0, r_i, n_i, c_in_i]);
    let spectrum = g.matmul(&analysis, &y1); // [B, R, L, C_in]
    let by_degree = g.transpose(&spectrum, &[2, 0, 1, 3]); // [L, B, R, C_in]
    let by_degree = g.reshape(&by_degree, &[l_i, -1, c_in_i]);
    let mixed = g.matmul(&by_degree, &mix); // [L, B*R, C_out]
    let mixed = g.reshape(&mixed, &[l_i, -1, r_i, c_out_i]);
    let mixed = g.transpose(&mixed, &[1, 2, 0, 3]); // [B, R, L, C_out]
    let z = g.matmul(&synthesis, &mixed); // [B, R, n_colat, C_out]
    let z = g.reshape(&z, &[0, r_i, n_i * c_out_i]);
    let maps = g.matmul(&dft, &z); // [B, n_lon, n_colat*C_out]
    Ok(g.reshape(&maps, &[0, n_i, n_i, c_out_i]))
}

/// The area-weighted 2x2 pooling on `[B, n, n, C]` -> `[B, n/2, n/2, C]`.
fn weighted_average_pool(
    g: &mut Graph,
    name: &str,
    pool: &WeightedAveragePool,
    x: &Value,
) -> Value {
    let n = pool.grid();
    let h = (n / 2) as i64;
    let fine = g.constant_f64(
        &format!("{name}.fine"),
        &tables::pooling_fine_weights(n),
        &[n, 1],
    );
    let coarse = g.constant_f64(
        &format!("{name}.coarse"),
        &tables::pooling_coarse_factors(n),
        &[n / 2, 1],
    );
    let weighted = g.mul(x, &fine); // colatitude weights on axis 2
    let blocks = g.reshape(&weighted, &[0, h, 2, h, 2, -1]);
    let sums = g.reduce_sum(&blocks, &[2, 4], false); // [B, n/2, n/2, C]
    g.mul(&sums, &coarse)
}
