//! DualPoseNet's inference forward at several batch sizes (every output: the explicit decoder's,
//! the feature and the implicit decoder's canonical coordinates, read back to the host): the
//! Burn side of the comparison with onnxruntime on the exported graph
//! (`scripts/onnx_latency.py`, `docs/benchmarks.md`, "ONNX").

use burn::prelude::*;
use serde::Serialize;

use crate::{Result, median_seconds};

/// What `dualpose bench forward` measures.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct ForwardSettings {
    /// `paper`, `small`, or a JSON file holding a `DualPoseNetConfig`.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ForwardSettings::default().config))]
    pub config: String,
    /// Batch sizes, comma-separated.
    #[cfg_attr(
        feature = "clap",
        arg(long, value_delimiter = ',', default_values_t = ForwardSettings::default().batches)
    )]
    pub batches: Vec<usize>,
    /// Timed repetitions per batch size (after one warm-up run).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ForwardSettings::default().iters))]
    pub iters: usize,
}

impl Default for ForwardSettings {
    fn default() -> Self {
        Self {
            config: "paper".into(),
            batches: vec![1, 8],
            iters: 10,
        }
    }
}

/// One batch size's latency.
#[derive(Debug, Clone, Serialize)]
pub struct ForwardRow {
    /// Instances per forward.
    pub batch: usize,
    /// Median milliseconds of one forward with every output read back.
    pub ms: f64,
    /// Its parts, each timed alone.
    pub parts: crate::model::ForwardParts,
    /// The largest products alone, on the network's own weights: the first aggregation FC
    /// (`[B, K] x [K, 1024]`), and the implicit decoder's first hidden layer as it runs
    /// (`[B, N, h1] x [h1, h2]`, the weight broadcast) and as one rank-2 product.
    pub products_ms: Products,
}

/// Milliseconds of the largest products of a forward, each alone.
#[derive(Debug, Clone, Serialize)]
pub struct Products {
    /// The first aggregation FC's product.
    pub aggregation_fc: f64,
    /// The implicit decoder's first hidden layer, rank 3 with the weight broadcast.
    pub implicit_rank3: f64,
    /// The same as one `[B N, h1] x [h1, h2]` product.
    pub implicit_rank2: f64,
}

/// Times the products of [`Products`] at batch `batch`.
fn products(
    model: &dualpose_model::DualPoseNet,
    config: &dualpose_model::DualPoseNetConfig,
    batch: usize,
    iters: usize,
    device: &Device,
) -> Result<Products> {
    use burn::tensor::Distribution;
    let ms = |f: &mut dyn FnMut() -> Result<()>| median_seconds(iters, f).map(|s| s * 1e3);
    let fc = &model.encoder.aggregation[0].weight.val();
    let [k, _] = fc.dims();
    let x: Tensor<2> = Tensor::random([batch, k], Distribution::Uniform(-1.0, 1.0), device);
    let aggregation_fc = ms(&mut || {
        let _ = x.clone().matmul(fc.clone()).into_data();
        Ok(())
    })?;
    let (implicit_rank3, implicit_rank2) =
        match model.implicit.as_ref().and_then(|d| d.hidden.first()) {
            Some(layer) => {
                let w = layer.weight.val();
                let [h1, _] = w.dims();
                let n = config.n_points;
                let h: Tensor<3> =
                    Tensor::random([batch, n, h1], Distribution::Uniform(-1.0, 1.0), device);
                let rank3 = ms(&mut || {
                    let _ = h.clone().matmul(w.clone().unsqueeze::<3>()).into_data();
                    Ok(())
                })?;
                let rank2 = ms(&mut || {
                    let _ = h
                        .clone()
                        .reshape([batch * n, h1])
                        .matmul(w.clone())
                        .into_data();
                    Ok(())
                })?;
                (rank3, rank2)
            }
            None => (f64::NAN, f64::NAN),
        };
    Ok(Products {
        aggregation_fc,
        implicit_rank3,
        implicit_rank2,
    })
}

/// The result (the JSON record of `bench forward --json`).
#[derive(Debug, Clone, Serialize)]
pub struct ForwardRecord {
    /// The configuration's name.
    pub config: String,
    /// The backend.
    pub backend: String,
    /// Rayon threads.
    pub threads: usize,
    /// One row per batch size.
    pub rows: Vec<ForwardRow>,
}

/// Times the forward of a seeded network of `settings.config` on `device` (no autodiff).
pub fn measure(
    backend: &str,
    device: &Device,
    settings: &ForwardSettings,
) -> Result<ForwardRecord> {
    let config = crate::model::load_config(&settings.config)?;
    let model = config.init_seeded(0, device)?;
    let mut rows = Vec::with_capacity(settings.batches.len());
    for &batch in &settings.batches {
        let input = crate::model::random_input(&config, batch.max(1), device);
        let seconds = median_seconds(settings.iters, || {
            let out = model.forward(input.clone());
            let _ = out.quaternion.into_data();
            let _ = out.translation.into_data();
            let _ = out.size.into_data();
            let _ = out.feature.into_data();
            if let Some(canonical) = out.canonical {
                let _ = canonical.into_data();
            }
            Ok(())
        })?;
        let parts = crate::model::forward_parts(&model, &input, settings.iters)?;
        let products_ms = products(&model, &config, batch.max(1), settings.iters, device)?;
        rows.push(ForwardRow {
            batch,
            ms: seconds * 1e3,
            parts,
            products_ms,
        });
    }
    Ok(ForwardRecord {
        config: settings.config.clone(),
        backend: backend.to_string(),
        threads: rayon::current_num_threads(),
        rows,
    })
}

impl ForwardRecord {
    /// The summary lines the command prints.
    pub fn summary(&self) -> String {
        let mut text = format!(
            "DualPoseNet {} forward, {} ({} threads)\n{:>6} {:>10} {:>10} {:>12} {:>10} {:>10}\n",
            self.config,
            self.backend,
            self.threads,
            "batch",
            "ms",
            "spherical",
            "aggregation",
            "explicit",
            "implicit"
        );
        for row in &self.rows {
            let p = &row.parts;
            text += &format!(
                "{:>6} {:>10.2} {:>10.2} {:>12.2} {:>10.2} {:>10.2}\n",
                row.batch, row.ms, p.spherical, p.aggregation, p.explicit, p.implicit
            );
        }
        for row in &self.rows {
            let p = &row.products_ms;
            text += &format!(
                "batch {}: products alone: first aggregation FC {:.2} ms; implicit first hidden layer {:.2} ms (rank 3), {:.2} ms (rank 2)\n",
                row.batch, p.aggregation_fc, p.implicit_rank3, p.implicit_rank2
            );
        }
        text
    }
}
