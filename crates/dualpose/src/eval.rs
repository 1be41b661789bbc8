//! `dualpose eval`: a checkpoint on the configuration's test split.

use anyhow::Result;
use clap::Args;
use dualpose_train::evaluate::{EvalRequest, evaluate};

use crate::backend::BackendArg;
use crate::config::{CheckpointArg, ConfigArgs};
use dualpose_train::progress::Bars;

/// Options of `dualpose eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The configuration and its overrides.
    #[command(flatten)]
    config: ConfigArgs,
    #[command(flatten)]
    checkpoint: CheckpointArg,
    #[command(flatten)]
    request: EvalRequest,
    #[command(flatten)]
    backend: BackendArg,
}

/// Runs `dualpose eval`.
pub fn run(args: EvalArgs) -> Result<()> {
    let config = args.config.load()?;
    let summary = evaluate(
        &config,
        &args.checkpoint.checkpoint,
        &args.backend.device()?,
        &args.request,
        &Bars::new(),
    )?;
    for (_, table) in &summary.tables {
        println!("\n{table}");
    }
    println!("\n{}", summary.summary);
    println!("results and reports in {}", summary.out.display());
    Ok(())
}
