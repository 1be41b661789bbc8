//! `dualpose`: the command-line front end of the DualPoseNet framework. Each command parses its
//! arguments, calls the libraries (`dualpose-train` above all) and prints the results.

mod backend;
mod bench;
mod config;
mod eval;
mod export;
mod infer;
mod metrics;
mod prepare;
mod progress;
mod synth;
mod train;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Category-level 6D object pose and size estimation with DualPoseNet.
#[derive(Debug, Parser)]
#[command(name = "dualpose", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Measure the speed of a component.
    Bench {
        #[command(subcommand)]
        target: bench::BenchTarget,
    },
    /// Evaluate NOCS result pickles: NOCS mAP, the combined metric, per class, with curves.
    Metrics(metrics::MetricsArgs),
    /// Train DualPoseNet from a TOML configuration.
    Train(train::TrainArgs),
    /// Plot the loss curves of a run (also while it trains).
    Plot(train::PlotArgs),
    /// Evaluate a checkpoint on a test split (NOCS metrics, variants, baseline).
    Eval(eval::EvalArgs),
    /// Poses, sizes and 3D boxes for the masked objects of one RGB-D frame.
    Infer(infer::InferArgs),
    /// Export a checkpoint's weights to safetensors.
    Export(export::ExportArgs),
    /// Turn the configured datasets into training caches.
    Prepare(prepare::PrepareArgs),
    /// Generate a synthetic dataset in the NOCS CAMERA / REAL file formats.
    Synth(synth::SynthArgs),
}

fn main() -> Result<()> {
    // Large tensors are reused from malloc's heap instead of being mapped and unmapped each
    // step; `DUALPOSE_DEFAULT_MALLOC=1` keeps glibc's defaults (for comparisons).
    if std::env::var_os("DUALPOSE_DEFAULT_MALLOC").is_none() {
        dualpose_train::memory::keep_freed_memory();
    }
    let cli = Cli::parse();
    match cli.command {
        Command::Bench { target } => bench::run(target),
        Command::Metrics(args) => metrics::run(args),
        Command::Synth(args) => synth::run(args),
        Command::Prepare(args) => prepare::run(args),
        Command::Train(args) => train::run(args),
        Command::Plot(args) => train::plot(args),
        Command::Export(args) => export::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Infer(args) => infer::run(args),
    }
}
