//! `dualpose export`: a checkpoint's weights as safetensors (names and layouts:
//! `docs/training.md`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use dualpose_train::export::{export, safetensors_index};

use crate::backend::BackendArg;
use crate::config::CheckpointArg;

/// Options of `dualpose export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    #[command(flatten)]
    checkpoint: CheckpointArg,
    /// Output `.safetensors` file.
    #[arg(long)]
    out: PathBuf,
    /// Print every tensor name with its dtype and shape.
    #[arg(long)]
    list: bool,
    #[command(flatten)]
    backend: BackendArg,
}

/// Runs `dualpose export`.
pub fn run(args: ExportArgs) -> Result<()> {
    export(
        &args.checkpoint.checkpoint,
        &args.out,
        &args.backend.device()?,
    )?;
    let index = safetensors_index(&args.out)?;
    let values: usize = index
        .iter()
        .map(|t| t.shape.iter().product::<usize>())
        .sum();
    println!(
        "wrote {} tensors ({values} values) to {}",
        index.len(),
        args.out.display()
    );
    if args.list {
        for t in index {
            println!("{}\t{}\t{:?}", t.name, t.dtype, t.shape);
        }
    }
    Ok(())
}
