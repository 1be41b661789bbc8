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
    #[cfg_attr(feature = "clap", arg(long, default_value = "paper"))]
    pub config: String,
    /// Batch sizes, comma-separated.
    #[cfg_attr(
        feature = "clap",
        arg(long, value_delimiter = ',', default_value = "1,8")
    )]
    pub batches: Vec<usize>,
    /// Timed repetitions per batch size (after one warm-up run).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 10))]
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
        rows.push(ForwardRow {
            batch,
            ms: seconds * 1e3,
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
            "DualPoseNet {} forward, {} ({} threads)\n{:>6} {:>12}\n",
            self.config, self.backend, self.threads, "batch", "ms"
        );
        for row in &self.rows {
            text += &format!("{:>6} {:>12.2}\n", row.batch, row.ms);
        }
        text
    }
}
