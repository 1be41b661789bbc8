//! `dualpose bench data`: generation, preparation and loading speed on a generated dataset.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::data::dataset::Dataset;
use clap::Args;
use dualpose_data::loader::{
    Augment, EpochSampler, Loader, SamplerState, TrainingSet, fetch, stack,
};
use dualpose_data::nocs::{Style, read_image_list};
use dualpose_data::prepare::{DatasetKind, PipelineSettings, PoseSource, PrepareJob, prepare};
use dualpose_synth::SynthConfig;
use serde::Serialize;

use dualpose_train::batch::{CacheDataset, PoseBatcher};

use crate::backend::BackendArg;

/// Options of `dualpose bench data`.
#[derive(Debug, Args)]
pub struct DataBenchArgs {
    /// Images to generate.
    #[arg(long, default_value_t = 200)]
    images: usize,
    /// Dataset style.
    #[arg(long, default_value = "camera")]
    style: Style,
    /// Worker threads for generation and preparation (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Grid of the cached maps.
    #[arg(long, default_value_t = 64)]
    grid: usize,
    /// Points per instance.
    #[arg(long, default_value_t = 1024)]
    points: usize,
    /// Batch size of the loader.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Batches to time.
    #[arg(long, default_value_t = 50)]
    batches: usize,
    /// The backend the batches are moved to.
    #[command(flatten)]
    backend: BackendArg,
    /// Working folder (default: a temporary folder, removed afterwards).
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Also write the result to this JSON file.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Debug, Serialize)]
struct DataRecord {
    style: String,
    threads: usize,
    images: usize,
    synth_images_per_second: f64,
    instances: usize,
    prepare_instances_per_second: f64,
    record_bytes: usize,
    batch: usize,
    loader_batches_per_second: f64,
    loader_samples_per_second: f64,
    to_device_batches_per_second: f64,
    backend: String,
}

/// Runs `dualpose bench data`.
pub fn run(args: DataBenchArgs) -> Result<()> {
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let temporary = args.dir.is_none();
    let dir = args.dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("dualpose-bench-data-{}", std::process::id()))
    });
    let result = measure(&args, threads, &dir);
    if temporary {
        let _ = std::fs::remove_dir_all(&dir);
    }
    let record = result?;
    println!(
        "{} style, {} threads: synth {:.1} images/s; prepare {:.1} instances/s ({} instances, {} KiB each); \
         loader {:.1} batches/s of {} ({:.0} samples/s); with the move to {} {:.1} batches/s",
        record.style,
        record.threads,
        record.synth_images_per_second,
        record.prepare_instances_per_second,
        record.instances,
        record.record_bytes / 1024,
        record.loader_batches_per_second,
        record.batch,
        record.loader_samples_per_second,
        record.backend,
        record.to_device_batches_per_second
    );
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&record)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn measure(args: &DataBenchArgs, threads: usize, dir: &std::path::Path) -> Result<DataRecord> {
    let data = dir.join("data");
    let mut synth = SynthConfig::new(args.style, args.images, 0);
    synth.threads = threads;
    synth.test_fraction = 0.0;
    synth.holdout_fraction = 0.0;
    let start = Instant::now();
    dualpose_synth::generate(&synth, &data, &|_, _| {}).context("generating the dataset")?;
    let synth_seconds = start.elapsed().as_secs_f64();

    let style_dir = data.join(match args.style {
        Style::Camera => "CAMERA",
        Style::Real => "Real",
    });
    let job = PrepareJob {
        root: data.clone(),
        images: read_image_list(&style_dir.join("train_list.txt"))?,
        dataset: DatasetKind::Nocs,
        style: args.style,
        pose_source: PoseSource::Coord,
        composed_depth: false,
        pipeline: PipelineSettings {
            grid: args.grid,
            n_points: args.points,
            min_points: 64,
        },
        seed: 0,
        shard_records: 4096,
        threads,
    };
    let cache = dir.join("cache");
    let start = Instant::now();
    let prepared = prepare(&job, &cache, &|_, _| {}).context("preparing the cache")?;
    let prepare_seconds = start.elapsed().as_secs_f64();
    let instances = prepared.manifest().len();

    let set = Arc::new(TrainingSet::open(std::slice::from_ref(&cache))?);
    let state = SamplerState {
        seed: 0,
        epoch: 0,
        position: 0,
    };
    let batch = args.batch.min(set.len());
    let sampler = EpochSampler::new(set.len(), batch, state).map_err(anyhow::Error::msg)?;
    // The loader alone: records fetched, stacked into flat arrays.
    let loader = {
        let set = set.clone();
        Loader::start(
            move |i| fetch(&set, i),
            |records, indices| stack(&records, indices),
            sampler.clone(),
            Augment::default(),
            4,
        )
    };
    let _ = loader.next_batch();
    let start = Instant::now();
    for _ in 0..args.batches {
        let (b, _) = loader.next_batch().context("loader stopped")?;
        b?;
    }
    let loader_seconds = start.elapsed().as_secs_f64();
    drop(loader);

    // What the trainer runs: the Burn dataset and batcher, up to tensors on the device.
    let device = args.backend.device()?;
    let loader = {
        let (dataset, device) = (CacheDataset::new(set), device.clone());
        Loader::start(
            move |i| dataset.get(i),
            move |records, indices| PoseBatcher.stack(records, indices, &device),
            sampler,
            Augment::default(),
            4,
        )
    };
    let _ = loader.next_batch();
    let start = Instant::now();
    for _ in 0..args.batches {
        let (b, _) = loader.next_batch().context("loader stopped")?;
        // Wait for the copy to finish.
        let _ = b?.input.points.sum().into_scalar::<f32>();
    }
    let device_seconds = start.elapsed().as_secs_f64();
    Ok(DataRecord {
        style: args.style.to_string(),
        threads,
        images: args.images,
        synth_images_per_second: args.images as f64 / synth_seconds,
        instances,
        prepare_instances_per_second: instances as f64 / prepare_seconds,
        record_bytes: dualpose_data::cache::record_bytes(args.grid, args.points),
        batch,
        loader_batches_per_second: args.batches as f64 / loader_seconds,
        loader_samples_per_second: (args.batches * batch) as f64 / loader_seconds,
        to_device_batches_per_second: args.batches as f64 / device_seconds,
        backend: args.backend.backend.name().to_string(),
    })
}
