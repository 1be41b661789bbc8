//! `dualpose bench`: speed measurements, printed as a table and optionally written as JSON.

mod data;
mod memory;
mod metrics;
mod model;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use burn::tensor::Distribution;
use clap::{Args, Subcommand};
use dualpose_sphere::{SphereTransform, SphericalConvConfig, TransformKind};
use serde::Serialize;

use crate::backend::Backend;

/// What to benchmark.
#[derive(Debug, Subcommand)]
pub enum BenchTarget {
    /// One spherical convolution layer (forward + backward) and the transforms alone, with the
    /// dense and the separated transform, on each requested backend.
    Sht(ShtArgs),
    /// The NOCS evaluator (`dualpose metrics`) on generated result frames.
    Metrics(metrics::MetricsBenchArgs),
    /// DualPoseNet: training samples/s, inference latency, refinement time.
    Model(model::ModelBenchArgs),
    /// Dataset generation, cache preparation and the training loader.
    Data(data::DataBenchArgs),
}

/// Options of `dualpose bench sht`.
#[derive(Debug, Args)]
pub struct ShtArgs {
    /// Backends to measure (repeatable); default: every compiled CPU backend.
    #[arg(long = "backend", value_enum)]
    backends: Vec<Backend>,
    /// Grid sizes n (repeatable).
    #[arg(long = "grid", default_values_t = [64, 32, 16])]
    grids: Vec<usize>,
    /// Batch size B.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Input channels of the layer.
    #[arg(long, default_value_t = 16)]
    channels_in: usize,
    /// Output channels of the layer.
    #[arg(long, default_value_t = 32)]
    channels_out: usize,
    /// Timed repetitions per measurement (after one warm-up run).
    #[arg(long, default_value_t = 3)]
    iters: usize,
    /// Also write the results to this JSON file.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// One measured configuration.
#[derive(Debug, Serialize)]
struct ShtRecord {
    backend: &'static str,
    grid: usize,
    transform: String,
    batch: usize,
    channels_in: usize,
    channels_out: usize,
    /// Median seconds of one forward + backward pass of the layer.
    conv_fwd_bwd_s: f64,
    /// Maps per second of the forward transform (analysis) of `batch * channels_in` maps.
    analysis_maps_per_s: f64,
    /// Maps per second of the inverse transform (synthesis) of `batch * channels_in` maps.
    synthesis_maps_per_s: f64,
}

/// Runs a benchmark target.
pub fn run(target: BenchTarget) -> Result<()> {
    match target {
        BenchTarget::Sht(args) => bench_sht(&args),
        BenchTarget::Metrics(args) => metrics::run(&args),
        BenchTarget::Model(args) => model::run(&args),
        BenchTarget::Data(args) => data::run(args),
    }
}

/// Median wall time of `iters` runs of `f`, after one warm-up run.
pub(crate) fn median_seconds(iters: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters.max(1) {
        let start = Instant::now();
        f()?;
        times.push(start.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// Forces the device to finish the work behind `t` by reading one value.
fn sync<const D: usize>(t: Tensor<D>) -> Result<f32> {
    t.sum()
        .into_data()
        .try_to_vec_as::<f32>()
        .map_err(|e| anyhow::anyhow!("reading a benchmark result: {e:?}"))?
        .first()
        .copied()
        .context("empty benchmark result")
}

fn bench_sht(args: &ShtArgs) -> Result<()> {
    let backends: Vec<Backend> = if args.backends.is_empty() {
        Backend::compiled()
            .iter()
            .copied()
            .filter(|b| *b != Backend::Wgpu)
            .collect()
    } else {
        args.backends.clone()
    };
    if backends.is_empty() {
        bail!("no backend to benchmark: pass --backend");
    }
    let mut records = Vec::new();
    println!(
        "{:<8} {:>4} {:<9} {:>16} {:>18} {:>18}",
        "backend", "n", "transform", "conv fwd+bwd ms", "analysis maps/s", "synthesis maps/s"
    );
    for &name in &backends {
        let device = name.device()?;
        for &grid in &args.grids {
            for kind in [TransformKind::Dense, TransformKind::Separated] {
                let record = measure(name, &device, grid, kind, args)
                    .with_context(|| format!("benchmarking {name} n = {grid} {kind}"))?;
                println!(
                    "{:<8} {:>4} {:<9} {:>16.1} {:>18.0} {:>18.0}",
                    record.backend,
                    record.grid,
                    record.transform,
                    record.conv_fwd_bwd_s * 1e3,
                    record.analysis_maps_per_s,
                    record.synthesis_maps_per_s
                );
                records.push(record);
            }
        }
    }
    println!();
    for pair in records.chunks(2) {
        if let [dense, separated] = pair {
            println!(
                "{} n = {}: separated is {:.2}x dense for conv fwd+bwd, {:.2}x for analysis, {:.2}x for synthesis",
                dense.backend,
                dense.grid,
                dense.conv_fwd_bwd_s / separated.conv_fwd_bwd_s,
                separated.analysis_maps_per_s / dense.analysis_maps_per_s,
                separated.synthesis_maps_per_s / dense.synthesis_maps_per_s
            );
        }
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&records)?;
        dualpose_io::write_atomically(path, text.as_bytes())
            .with_context(|| format!("writing benchmark results to {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn measure(
    name: Backend,
    device: &Device,
    grid: usize,
    kind: TransformKind,
    args: &ShtArgs,
) -> Result<ShtRecord> {
    let (batch, c_in) = (args.batch, args.channels_in);
    let autodiff = device.clone().autodiff();
    let layer = SphericalConvConfig::new(grid, c_in, args.channels_out)
        .with_transform(kind)
        .init(&autodiff)?;
    let input = Tensor::<4>::random(
        [grid, grid, batch, c_in],
        Distribution::Uniform(-1.0, 1.0),
        &autodiff,
    );
    let conv_fwd_bwd_s = median_seconds(args.iters, || {
        let loss = layer.forward(input.clone()).powi_scalar(2).mean();
        let grads = loss.backward();
        let grad = layer
            .weight
            .val()
            .grad(&grads)
            .context("no gradient reached the weights")?;
        sync(grad)?;
        Ok(())
    })?;

    let transform = SphereTransform::new(grid, kind, device)?;
    let maps = Tensor::<4>::random(
        [grid, grid, batch, c_in],
        Distribution::Uniform(-1.0, 1.0),
        device,
    );
    let spectrum = transform.analysis(maps.clone());
    let map_count = (batch * c_in) as f64;
    let analysis_s = median_seconds(args.iters, || {
        sync(transform.analysis(maps.clone()))?;
        Ok(())
    })?;
    let synthesis_s = median_seconds(args.iters, || {
        sync(transform.synthesis(spectrum.clone()))?;
        Ok(())
    })?;
    Ok(ShtRecord {
        backend: name.name(),
        grid,
        transform: kind.to_string(),
        batch,
        channels_in: c_in,
        channels_out: args.channels_out,
        conv_fwd_bwd_s,
        analysis_maps_per_s: map_count / analysis_s,
        synthesis_maps_per_s: map_count / synthesis_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_args(json: Option<PathBuf>) -> ShtArgs {
        ShtArgs {
            backends: Backend::compiled()
                .iter()
                .copied()
                .filter(|b| *b != Backend::Wgpu)
                .collect(),
            grids: vec![8, 4],
            batch: 2,
            channels_in: 2,
            channels_out: 3,
            iters: 1,
            json,
        }
    }

    #[test]
    fn sht_bench_measures_every_configuration_and_writes_json() {
        let dir = std::env::temp_dir().join(format!("dualpose-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("sht.json");
        let args = small_args(Some(path.clone()));
        bench_sht(&args).unwrap();
        let records: Vec<serde_json::Value> =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(records.len(), args.backends.len() * 2 * 2);
        for record in &records {
            for key in [
                "conv_fwd_bwd_s",
                "analysis_maps_per_s",
                "synthesis_maps_per_s",
            ] {
                let value = record[key].as_f64().unwrap();
                assert!(value.is_finite() && value > 0.0, "{key} = {value}");
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn invalid_grid_is_reported_with_context() {
        let mut args = small_args(None);
        args.grids = vec![6, 3];
        let err = format!("{:#}", bench_sht(&args).unwrap_err());
        assert!(
            err.contains("n = 3") && err.contains("grid size 3"),
            "{err}"
        );
    }
}
