//! `dualpose export`: a checkpoint's weights as safetensors (names and layouts:
//! `docs/training.md`), or its network as an ONNX graph (`docs/deployment.md`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use dualpose_train::export::{
    OnnxSample, OnnxSource, describe_index, export, export_onnx, safetensors_index,
};

use crate::backend::BackendArg;

/// What `dualpose export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// The weights, by module path.
    Safetensors,
    /// The network as an ONNX graph with its weights.
    Onnx,
}

/// Options of `dualpose export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// A checkpoint folder, its `model.bpk`, or a run folder (its newest checkpoint; VI-Net's
    /// translation-and-size network is the run's `ts` folder).
    #[arg(long, required_unless_present = "untrained")]
    checkpoint: Option<PathBuf>,
    /// Output file.
    #[arg(long)]
    out: PathBuf,
    /// `safetensors` (the weights) or `onnx` (the network).
    #[arg(long, value_enum, default_value_t = Format::Safetensors)]
    format: Format,
    /// ONNX only: export a preset's seeded initial weights instead of a checkpoint, as
    /// KIND:PRESET (`dualposenet`, `vinet` or `vinet-ts`; `paper` or `small`).
    #[arg(long, conflicts_with = "checkpoint", value_name = "KIND:PRESET")]
    untrained: Option<String>,
    /// The seed of `--untrained`.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// ONNX only: also write seeded sample inputs and this build's outputs on them to this
    /// safetensors file (`input/NAME`, `output/NAME`), to check a runtime against.
    #[arg(long)]
    sample: Option<PathBuf>,
    /// Instances in the sample.
    #[arg(long, default_value_t = 2)]
    sample_batch: usize,
    /// Print every tensor name with its dtype and shape (safetensors).
    #[arg(long)]
    list: bool,
    #[command(flatten)]
    backend: BackendArg,
}

/// Runs `dualpose export`.
pub fn run(args: ExportArgs) -> Result<()> {
    let device = args.backend.device()?;
    if args.format == Format::Onnx {
        return run_onnx(&args, &device);
    }
    if args.untrained.is_some() || args.sample.is_some() {
        bail!("--untrained and --sample are options of --format onnx");
    }
    let checkpoint = args
        .checkpoint
        .as_deref()
        .context("--checkpoint is required")?;
    export(checkpoint, &args.out, &device)?;
    let index = safetensors_index(&args.out)?;
    println!("{}", describe_index(&index, &args.out, args.list));
    Ok(())
}

fn run_onnx(args: &ExportArgs, device: &burn::tensor::Device) -> Result<()> {
    let source = match (&args.checkpoint, &args.untrained) {
        (Some(path), _) => OnnxSource::Checkpoint(path),
        (None, Some(spec)) => OnnxSource::untrained(spec, args.seed)?,
        (None, None) => bail!("--checkpoint or --untrained is required"),
    };
    let sample = args.sample.as_deref().map(|path| OnnxSample {
        path,
        batch: args.sample_batch,
        seed: args.seed,
    });
    let summary = export_onnx(source, &args.out, sample, device)?;
    println!("{}", summary.describe(&args.out));
    if let Some(path) = &args.sample {
        println!(
            "wrote a sample of {} to {}",
            args.sample_batch,
            path.display()
        );
    }
    Ok(())
}
