//! `dualpose`: the command-line front end of the DualPoseNet framework. Each command parses its
//! arguments, calls the libraries (`dualpose-train` above all) and prints the results.

mod backend;
mod bench;
mod check;
mod config;
mod eval;
mod export;
mod gradients;
mod infer;
mod memory;
mod metrics;
mod prepare;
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
    /// Train a model (DualPoseNet or VI-Net, by `[model] kind`) from a TOML configuration.
    Train(train::TrainArgs),
    /// Plot the loss curves of a run (also while it trains).
    Plot(train::PlotArgs),
    /// Evaluate a checkpoint on a test split (NOCS mAP and the combined metric, or ADD-S and ADD(-S) for YCB-Video and LineMOD; variants, baseline).
    Eval(eval::EvalArgs),
    /// Poses, sizes and 3D boxes for the masked objects of one RGB-D frame.
    Infer(infer::InferArgs),
    /// Export a checkpoint's weights to safetensors, or its network to ONNX (`--format onnx`).
    Export(export::ExportArgs),
    /// The gradient norm of each loss term at a checkpoint, and its residuals against Huber's delta.
    Gradients(gradients::GradientsArgs),
    /// Read every file of the configured splits once and report each problem by kind.
    CheckData(check::CheckArgs),
    /// Turn the configured datasets into training caches.
    Prepare(prepare::PrepareArgs),
    /// Generate a synthetic dataset in the file formats of NOCS CAMERA or REAL, YCB-Video or LineMOD.
    Synth(synth::SynthArgs),
}

fn main() -> std::process::ExitCode {
    // Large tensors are reused from malloc's heap instead of being mapped and unmapped each
    // step; `DUALPOSE_DEFAULT_MALLOC=1` keeps glibc's defaults (for comparisons).
    if std::env::var_os("DUALPOSE_DEFAULT_MALLOC").is_none() {
        memory::keep_freed_memory();
    }
    let cli = Cli::parse();
    match run(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", dualpose_train::describe_error(e.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Bench { target } => bench::run(target),
        Command::Metrics(args) => metrics::run(args),
        Command::Synth(args) => synth::run(args),
        Command::CheckData(args) => check::run(args),
        Command::Prepare(args) => prepare::run(args),
        Command::Train(args) => train::run(args),
        Command::Plot(args) => train::plot(args),
        Command::Export(args) => export::run(args),
        Command::Gradients(args) => gradients::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Infer(args) => infer::run(args),
    }
}

#[cfg(test)]
mod tests {
    use anyhow::Context;

    fn describe(error: &anyhow::Error) -> String {
        dualpose_train::describe_error(error.as_ref())
    }

    #[test]
    fn an_error_names_each_cause_once_and_a_full_disk_in_words() {
        let io = std::io::Error::from(std::io::ErrorKind::StorageFull);
        let library = dualpose_data::DataError::io(std::path::Path::new("/runs/a/x.bin"), io);
        let error = Err::<(), _>(library)
            .context("writing the checkpoint")
            .unwrap_err();
        let message = describe(&error);
        assert_eq!(message.matches("/runs/a/x.bin").count(), 1, "{message}");
        assert!(
            message.starts_with("writing the checkpoint: /runs/a/x.bin: "),
            "{message}"
        );
        assert!(message.ends_with("(the disk is full: free space there, or write elsewhere)"));
        let plain = anyhow::anyhow!("no such checkpoint");
        assert_eq!(describe(&plain), "no such checkpoint");
    }
}
