//! `dualpose eval`: a checkpoint on the configuration's test split.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, ValueEnum};
use dualpose_train::evaluate::{Baseline, EvalRequest, evaluate};

use crate::backend::BackendArg;
use crate::config::{CheckpointArg, ConfigArgs};
use dualpose_train::progress::Bars;

/// A non-learned baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BaselineArg {
    /// Centroid, principal axes and the extents along them.
    Pca,
}

/// Options of `dualpose eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The configuration and its overrides.
    #[command(flatten)]
    config: ConfigArgs,
    #[command(flatten)]
    checkpoint: CheckpointArg,
    /// Refine each instance (the paper's refined learning of pose consistency).
    #[arg(long)]
    refine: bool,
    /// Report every variant side by side: explicit, implicit (Umeyama), and refined with
    /// `--refine` (NOCS splits).
    #[arg(long)]
    variants: bool,
    /// Also evaluate a non-learned baseline (NOCS splits).
    #[arg(long, value_enum)]
    baseline: Option<BaselineArg>,
    /// Output folder (default: `eval/test` in the checkpoint's run folder).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Recompute images whose result files exist (NOCS splits).
    #[arg(long)]
    overwrite: bool,
    /// Use the frames' ground-truth instance masks (`*_mask.png` with the classes of
    /// `*_meta.txt`, score 1) instead of the detections of the pickles (NOCS splits).
    #[arg(long)]
    gt_masks: bool,
    /// Apply the run's second stage (DualPoseNet (Iterative), `[iterative]` iterations): the
    /// `iterative` variant, and `refined+iterative` with `--refine` (YCB-Video and LineMOD
    /// splits).
    #[arg(long)]
    iterative: bool,
    /// A VI-Net run folder or checkpoint: its rotation on this checkpoint's translation and size
    /// is reported as the `vinet` variant (NOCS splits).
    #[arg(long, value_name = "RUN")]
    vinet: Option<PathBuf>,
    /// Evaluate only the first N images (frames).
    #[arg(long)]
    images: Option<usize>,
    #[command(flatten)]
    backend: BackendArg,
}

/// Runs `dualpose eval`.
pub fn run(args: EvalArgs) -> Result<()> {
    let config = args.config.load()?;
    let request = EvalRequest {
        refine: args.refine,
        variants: args.variants,
        baseline: args.baseline.map(|BaselineArg::Pca| Baseline::Pca),
        overwrite: args.overwrite,
        gt_masks: args.gt_masks,
        iterative: args.iterative,
        vinet: args.vinet,
        limit: args.images,
        out: args.out,
    };
    let summary = evaluate(
        &config,
        &args.checkpoint.checkpoint,
        &args.backend.device()?,
        &request,
        &Bars::new(),
    )?;
    for (_, table) in &summary.tables {
        println!("\n{table}");
    }
    println!("\n{}", summary.summary);
    println!("results and reports in {}", summary.out.display());
    Ok(())
}
