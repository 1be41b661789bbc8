//! `dualpose gradients`: the gradient norm of each loss term at a checkpoint.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use dualpose_train::term_gradients;

use crate::backend::BackendArg;
use crate::config::{CheckpointArg, ConfigArgs};
use dualpose_train::progress::Bars;

/// Options of `dualpose gradients`.
#[derive(Debug, Args)]
pub struct GradientsArgs {
    /// The configuration (its loss, caches and batch size) and its overrides.
    #[command(flatten)]
    config: ConfigArgs,
    #[command(flatten)]
    checkpoint: CheckpointArg,
    /// Training batches to average over (drawn in the order of `optim.seed`).
    #[arg(long, default_value_t = 8)]
    batches: usize,
    /// Also write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    #[command(flatten)]
    backend: BackendArg,
}

/// Runs `dualpose gradients`: prints the table of terms and residuals.
pub fn run(args: GradientsArgs) -> Result<()> {
    let config = args.config.load()?;
    let report = term_gradients(
        &config,
        &args.checkpoint.checkpoint,
        args.batches,
        &args.backend.device()?,
        &Bars::new(),
    )?;
    print!("{report}");
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        dualpose_io::write_atomically(path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
