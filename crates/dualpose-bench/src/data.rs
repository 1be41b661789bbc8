//! `dualpose bench data`: generation, preparation and loading speed on a generated dataset.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::data::dataset::Dataset;
use burn::tensor::Device;
use dualpose_data::cache::RecordForm;
use dualpose_data::loader::{
    Augment, EpochSampler, Loader, SamplerState, TrainingSet, fetch, stack,
};
use dualpose_data::nocs::{Style, read_image_list};
use dualpose_data::prepare::{DatasetKind, PipelineSettings, PoseSource, PrepareJob, prepare};
use dualpose_synth::SynthConfig;
use serde::Serialize;

use dualpose_train::Context;
use dualpose_train::{CacheDataset, PoseBatcher};

use crate::{Result, TrainError};

/// What `dualpose bench data` measures.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct DataSettings {
    /// Images to generate.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = DataSettings::default().images))]
    pub images: usize,
    /// Dataset style.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = DataSettings::default().style))]
    pub style: Style,
    /// Worker threads for generation and preparation (default: all cores).
    #[cfg_attr(feature = "clap", arg(long))]
    pub threads: Option<usize>,
    /// Grid of the cached maps.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = DataSettings::default().grid))]
    pub grid: usize,
    /// Points per instance.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = DataSettings::default().points))]
    pub points: usize,
    /// Batch size of the loader.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = DataSettings::default().batch))]
    pub batch: usize,
    /// Batches to time.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = DataSettings::default().batches))]
    pub batches: usize,
    /// Working folder (default: a temporary folder, removed afterwards).
    #[cfg_attr(feature = "clap", arg(long))]
    pub dir: Option<PathBuf>,
    /// Cache record forms, each prepared and loaded from the same generated data, side by side
    /// (repeatable: `--form exact --form compact`; default exact).
    #[cfg_attr(feature = "clap", arg(long = "form"))]
    pub forms: Vec<RecordForm>,
}

impl Default for DataSettings {
    fn default() -> Self {
        Self {
            images: 200,
            style: Style::Camera,
            threads: None,
            grid: 64,
            points: 1024,
            batch: 64,
            batches: 50,
            dir: None,
            forms: Vec::new(),
        }
    }
}

/// The result (the JSON record of `bench data --json`).
#[derive(Debug, Clone, Serialize)]
#[allow(missing_docs)]
pub struct DataRecord {
    pub style: String,
    pub threads: usize,
    pub images: usize,
    pub synth_images_per_second: f64,
    pub instances: usize,
    pub batch: usize,
    pub backend: String,
    /// One entry per record form, in the order asked.
    pub forms: Vec<FormRecord>,
}

/// Preparation and loading in one record form.
#[derive(Debug, Clone, Serialize)]
#[allow(missing_docs)]
pub struct FormRecord {
    pub form: String,
    pub record_bytes: usize,
    /// Bytes of the whole cache folder over its instances (shards, headers and manifest).
    pub cache_bytes_per_instance: f64,
    pub prepare_instances_per_second: f64,
    pub loader_batches_per_second: f64,
    pub loader_samples_per_second: f64,
    pub to_device_batches_per_second: f64,
}

/// Generates, prepares and loads a dataset of `settings`, the batches moved to `device` (named
/// `backend`).
pub fn measure(backend: &str, device: &Device, settings: &DataSettings) -> Result<DataRecord> {
    let threads = settings.threads.unwrap_or_else(crate::cores);
    let temporary = settings.dir.is_none();
    let dir = settings.dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("dualpose-bench-data-{}", std::process::id()))
    });
    let result = measure_in(backend, device, settings, threads, &dir);
    if temporary {
        let _ = std::fs::remove_dir_all(&dir);
    }
    result
}

impl DataRecord {
    /// The summary: generation, then one line per record form.
    pub fn summary(&self) -> String {
        let mut out = format!(
            "{} style, {} threads: synth {:.1} images/s; {} instances; batches of {}, moved to {}",
            self.style,
            self.threads,
            self.synth_images_per_second,
            self.instances,
            self.batch,
            self.backend
        );
        for f in &self.forms {
            out.push_str(&format!(
                "\n  {}: {} bytes per record ({:.0} on disk); prepare {:.1} instances/s; loader {:.1} batches/s ({:.0} samples/s); with the move {:.1} batches/s",
                f.form,
                f.record_bytes,
                f.cache_bytes_per_instance,
                f.prepare_instances_per_second,
                f.loader_batches_per_second,
                f.loader_samples_per_second,
                f.to_device_batches_per_second
            ));
        }
        out
    }
}

fn measure_in(
    backend: &str,
    device: &Device,
    args: &DataSettings,
    threads: usize,
    dir: &Path,
) -> Result<DataRecord> {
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
        policy: Default::default(),
        form: RecordForm::Exact,
    };
    let forms = if args.forms.is_empty() {
        vec![RecordForm::Exact]
    } else {
        args.forms.clone()
    };
    let mut measured = Vec::new();
    let mut instances = 0;
    let mut batch = args.batch;
    for form in forms {
        let job = PrepareJob {
            form,
            ..job.clone()
        };
        let cache = dir.join(format!("cache-{form}"));
        let (record, count, used_batch) = measure_form(device, args, &job, &cache)?;
        (instances, batch) = (count, used_batch);
        measured.push(record);
    }
    Ok(DataRecord {
        style: args.style.to_string(),
        threads,
        images: args.images,
        synth_images_per_second: args.images as f64 / synth_seconds,
        instances,
        batch,
        backend: backend.to_string(),
        forms: measured,
    })
}

/// Prepares `job` into `cache` and times the loader over it: the record, the instances and
/// the batch size used.
fn measure_form(
    device: &Device,
    args: &DataSettings,
    job: &PrepareJob,
    cache: &Path,
) -> Result<(FormRecord, usize, usize)> {
    let start = Instant::now();
    let prepared = prepare(job, cache, &|_, _| {}).context("preparing the cache")?;
    let prepare_seconds = start.elapsed().as_secs_f64();
    let instances = prepared.manifest().len();
    let record_bytes = prepared.manifest().record_bytes;
    let cache_bytes = folder_bytes(cache)?;

    let set = Arc::new(TrainingSet::open(&[cache.to_path_buf()])?);
    let state = SamplerState {
        seed: 0,
        epoch: 0,
        position: 0,
    };
    let batch = args.batch.min(set.len());
    let sampler = EpochSampler::new(set.len(), batch, state).map_err(TrainError::invalid)?;
    // The loader alone: records fetched, stacked into flat arrays.
    let loader = {
        let set = set.clone();
        Loader::start(
            move |i| fetch(&set, i),
            |records, indices, _| stack(&records, indices),
            sampler.clone(),
            Augment::default(),
            4,
        )
    };
    let _ = loader.next_batch();
    let start = Instant::now();
    for _ in 0..args.batches {
        let (b, _) = loader
            .next_batch()
            .ok_or_else(|| TrainError::invalid("loader stopped"))?;
        b?;
    }
    let loader_seconds = start.elapsed().as_secs_f64();
    drop(loader);

    // What the trainer runs: the Burn dataset and batcher, up to tensors on the device.
    let loader = {
        let (dataset, device) = (CacheDataset::new(set), device.clone());
        Loader::start(
            move |i| dataset.get(i),
            move |records, indices, _| PoseBatcher.stack(records, indices, &device),
            sampler,
            Augment::default(),
            4,
        )
    };
    let _ = loader.next_batch();
    let start = Instant::now();
    for _ in 0..args.batches {
        let (b, _) = loader
            .next_batch()
            .ok_or_else(|| TrainError::invalid("loader stopped"))?;
        // Wait for the copy to finish.
        let _ = b?.input.points.sum().into_scalar::<f32>();
    }
    let device_seconds = start.elapsed().as_secs_f64();
    let record = FormRecord {
        form: job.form.to_string(),
        record_bytes,
        cache_bytes_per_instance: cache_bytes as f64 / instances.max(1) as f64,
        prepare_instances_per_second: instances as f64 / prepare_seconds,
        loader_batches_per_second: args.batches as f64 / loader_seconds,
        loader_samples_per_second: (args.batches * batch) as f64 / loader_seconds,
        to_device_batches_per_second: args.batches as f64 / device_seconds,
    };
    Ok((record, instances, batch))
}

/// The bytes of the files directly in `dir`.
fn folder_bytes(dir: &Path) -> Result<u64> {
    let entries = std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))?;
    let mut total = 0;
    for entry in entries.flatten() {
        total += entry.metadata().map(|m| m.len()).unwrap_or(0);
    }
    Ok(total)
}
