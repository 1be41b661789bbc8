//! `dualpose bench`: the measurements of `dualpose-bench`, printed, and optionally written as
//! JSON.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use dualpose_bench::data::DataSettings;
use dualpose_bench::forward::ForwardSettings;
use dualpose_bench::metrics::MetricsSettings;
use dualpose_bench::model::ModelSettings;
use dualpose_bench::sht::ShtSettings;
use dualpose_bench::vinet::VINetSettings;
use dualpose_bench::{data, forward, metrics, model, sht, vinet, write_json};

use crate::backend::{Backend, BackendArg};

/// What to benchmark.
#[derive(Debug, Subcommand)]
pub enum BenchTarget {
    /// One spherical convolution layer (forward + backward) and the transforms alone, with the
    /// dense and the separated transform, on each requested backend.
    Sht(ShtArgs),
    /// The NOCS evaluator (`dualpose metrics`) on generated result frames.
    Metrics(Measured<MetricsSettings>),
    /// DualPoseNet: training samples/s, inference latency, refinement time.
    Model(OnBackend<ModelSettings>),
    /// DualPoseNet's inference forward at several batch sizes (the Burn side of
    /// `scripts/onnx_latency.py`).
    Forward(OnBackend<ForwardSettings>),
    /// VI-Net: training samples/s, inference latency and its parts, peak memory.
    Vinet(OnBackend<VINetSettings>),
    /// Dataset generation, cache preparation and the training loader.
    Data(OnBackend<DataSettings>),
}

/// A benchmark's settings and where its results go.
#[derive(Debug, Args)]
pub struct Measured<S: clap::Args> {
    #[command(flatten)]
    settings: S,
    /// Also write the results to this JSON file.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// A benchmark's settings on one backend.
#[derive(Debug, Args)]
pub struct OnBackend<S: clap::Args> {
    #[command(flatten)]
    measured: Measured<S>,
    #[command(flatten)]
    backend: BackendArg,
}

/// Options of `dualpose bench sht`.
#[derive(Debug, Args)]
pub struct ShtArgs {
    /// Backends to measure (repeatable); default: every compiled CPU backend.
    #[arg(long = "backend", value_parser = crate::backend::parser())]
    backends: Vec<Backend>,
    #[command(flatten)]
    measured: Measured<ShtSettings>,
}

/// Runs a benchmark target.
pub fn run(target: BenchTarget) -> Result<()> {
    match target {
        BenchTarget::Sht(args) => bench_sht(&args),
        BenchTarget::Metrics(args) => {
            let record = metrics::measure(&args.settings)?;
            println!("{}", record.summary());
            write(&args.json, &[&record])
        }
        BenchTarget::Model(args) => args.run(model::measure, |r| r.summary()),
        BenchTarget::Forward(args) => args.run(forward::measure, |r| r.summary()),
        BenchTarget::Vinet(args) => args.run(vinet::measure, |r| r.summary()),
        BenchTarget::Data(args) => args.run(data::measure, |r| r.summary()),
    }
}

impl<S: clap::Args> OnBackend<S> {
    /// Measures with `measure` on the chosen backend, prints the `summary` and writes the JSON.
    fn run<R: serde::Serialize>(
        &self,
        measure: impl Fn(&str, &burn::tensor::Device, &S) -> dualpose_train::Result<R>,
        summary: impl Fn(&R) -> String,
    ) -> Result<()> {
        let name = self.backend.backend.name();
        let record = measure(name, &self.backend.device()?, &self.measured.settings)?;
        let text = summary(&record);
        match text.ends_with('\n') {
            true => print!("{text}"),
            false => println!("{text}"),
        }
        write(&self.measured.json, &record)
    }
}

fn bench_sht(args: &ShtArgs) -> Result<()> {
    let backends: Vec<Backend> = if args.backends.is_empty() {
        let cpu = Backend::compiled().iter().copied();
        cpu.filter(|b| *b != Backend::Wgpu).collect()
    } else {
        args.backends.clone()
    };
    if backends.is_empty() {
        bail!("no backend to benchmark: pass --backend");
    }
    let mut records = Vec::new();
    for backend in backends {
        let device = backend.device()?;
        records.extend(sht::measure(
            backend.name(),
            &device,
            &args.measured.settings,
        )?);
    }
    print!("{}", sht::table(&records));
    write(&args.measured.json, &records)
}

/// Writes `value` to `json` when given.
fn write<T: serde::Serialize + ?Sized>(json: &Option<PathBuf>, value: &T) -> Result<()> {
    if let Some(path) = json {
        write_json(path, value)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
