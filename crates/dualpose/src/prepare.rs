//! `dualpose prepare`: datasets to training caches (and the synthetic dataset first, when the
//! configuration asks for one that is missing).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use dualpose_data::nocs::{CLASS_NAMES, read_image_list};
use dualpose_data::prepare::{DatasetKind, PipelineSettings, PrepareJob, Prepared, prepare};
use dualpose_synth::SynthConfig;

use crate::config::{Config, ConfigArgs, SourceSection};
use crate::progress::Progress;

/// Options of `dualpose prepare`.
#[derive(Debug, Args)]
pub struct PrepareArgs {
    /// The configuration and its overrides.
    #[command(flatten)]
    config: ConfigArgs,
    /// Cache folder (default: `data.cache_dir`).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Generates `[data.synthesize]` when its folder has no `synth.json` yet.
pub fn ensure_synthetic(config: &Config) -> Result<()> {
    let Some(s) = &config.data.synthesize else {
        return Ok(());
    };
    if s.root.join("synth.json").is_file() {
        return Ok(());
    }
    if s.root.exists() && std::fs::read_dir(&s.root).is_ok_and(|mut d| d.next().is_some()) {
        bail!(
            "{} exists without synth.json (an interrupted generation?); remove it to regenerate",
            s.root.display()
        );
    }
    eprintln!(
        "generating {} {} images into {}",
        s.images,
        s.style,
        s.root.display()
    );
    let mut synth = SynthConfig::new(s.style, s.images, s.seed);
    synth.threads = config.workers();
    if let Some(v) = s.views_per_scene {
        synth.views_per_scene = v;
    }
    if let Some(v) = s.train_models {
        synth.train_models = v;
    }
    if let Some(v) = s.test_models {
        synth.test_models = v;
    }
    let reporter = Progress::new("synth", "images");
    let summary = dualpose_synth::generate(&synth, &s.root, &|d, t| reporter.update(d, t, ""))
        .with_context(|| format!("generating {}", s.root.display()))?;
    eprintln!(
        "generated {} images in {:.1} s",
        summary.images.iter().sum::<usize>(),
        summary.seconds
    );
    Ok(())
}

/// The cache folders of the training sources and of the validation split.
pub fn cache_dirs(config: &Config, out: &Path) -> (Vec<PathBuf>, Option<PathBuf>) {
    let train = (0..config.data.train.len())
        .map(|k| out.join(format!("train-{k}")))
        .collect();
    let val = config.data.val.as_ref().map(|_| out.join("val"));
    (train, val)
}

fn job(config: &Config, source: &SourceSection) -> Result<PrepareJob> {
    let model = config.model_config()?;
    let (dataset, images) = match source.kind.as_str() {
        "ycb" => {
            let list = source.root.join(&source.list);
            let images = read_image_list(&list)
                .with_context(|| format!("reading the frame list {}", list.display()))?;
            let dataset = DatasetKind::Ycb {
                classes: source.classes.clone(),
                models: source.models.clone(),
            };
            (dataset, images)
        }
        "linemod" => {
            let objects = if source.objects.is_empty() {
                dualpose_data::linemod::OBJECTS.to_vec()
            } else {
                source.objects.clone()
            };
            let mut images = Vec::new();
            for obj in objects {
                let list = dualpose_data::linemod::object_dir(&source.root, obj)
                    .join(format!("{}.txt", source.list));
                let frames = dualpose_data::linemod::read_frame_list(&list)
                    .with_context(|| format!("reading {}", list.display()))?;
                images.extend(frames.into_iter().map(|f| format!("{obj:02}/{f:04}")));
            }
            (DatasetKind::Linemod, images)
        }
        _ => {
            let style_dir = source.root.join(match source.style {
                dualpose_data::nocs::Style::Camera => "CAMERA",
                dualpose_data::nocs::Style::Real => "Real",
            });
            let list = style_dir.join(&source.list);
            let images = read_image_list(&list)
                .with_context(|| format!("reading the image list {}", list.display()))?;
            (DatasetKind::Nocs, images)
        }
    };
    Ok(PrepareJob {
        root: source.root.clone(),
        dataset,
        images,
        style: source.style,
        pose_source: source.pose_source,
        composed_depth: source.composed_depth,
        pipeline: PipelineSettings {
            grid: model.grid,
            n_points: model.n_points,
            min_points: config.data.min_points,
        },
        seed: config.data.seed,
        shard_records: config.data.shard_records,
        threads: config.workers(),
    })
}

/// Prepares every cache of the configuration (skipping up-to-date ones) and returns the
/// training cache folders and the validation cache folder.
pub fn prepare_all(config: &Config, out: &Path) -> Result<(Vec<PathBuf>, Option<PathBuf>)> {
    ensure_synthetic(config)?;
    if config.data.train.is_empty() {
        bail!("the configuration lists no training source ([[data.train]])");
    }
    let (train_dirs, val_dir) = cache_dirs(config, out);
    let mut work: Vec<(&SourceSection, &PathBuf)> =
        config.data.train.iter().zip(&train_dirs).collect();
    if let (Some(val), Some(dir)) = (&config.data.val, &val_dir) {
        work.push((val, dir));
    }
    for (source, dir) in work {
        let job = job(config, source)?;
        let start = Instant::now();
        let reporter = Progress::new(format!("prepare {}", dir.display()), "images");
        let result = prepare(&job, dir, &|d, t| reporter.update(d, t, "")).with_context(|| {
            format!(
                "preparing {} into {}",
                source.root.join(&source.list).display(),
                dir.display()
            )
        })?;
        let seconds = start.elapsed().as_secs_f64();
        report(dir, &result, seconds, source.kind == "nocs");
    }
    Ok((train_dirs, val_dir))
}

fn report(dir: &Path, result: &Prepared, seconds: f64, nocs: bool) {
    let m = result.manifest();
    let per_class: Vec<String> = m
        .classes
        .iter()
        .enumerate()
        .filter(|(_, n)| **n > 0)
        .map(|(c, n)| match (nocs, CLASS_NAMES.get(c)) {
            (true, Some(name)) => format!("{name} {n}"),
            _ => format!("class {c}: {n}"),
        })
        .collect();
    match result {
        Prepared::UpToDate(_) => println!("{}: up to date, {} instances", dir.display(), m.len()),
        Prepared::Built(_) => println!(
            "{}: {} instances from {} images in {seconds:.1} s ({:.1} instances/s; {})",
            dir.display(),
            m.len(),
            m.images.len(),
            m.len() as f64 / seconds.max(1e-9),
            per_class.join(", ")
        ),
    }
    let s = &m.skipped;
    println!(
        "  skipped: {} incomplete, {} oversized and {} empty images; instances: {} too few points, {} no alignment, {} missing model, {} not in mask, {} excluded",
        s.incomplete_images,
        s.oversized_images,
        s.empty_images,
        s.too_few_points,
        s.no_alignment,
        s.missing_model,
        s.not_in_mask,
        s.excluded
    );
}

/// Runs `dualpose prepare`.
pub fn run(args: PrepareArgs) -> Result<()> {
    let config = args.config.load()?;
    let out = args.out.unwrap_or_else(|| config.data.cache_dir.clone());
    prepare_all(&config, &out)?;
    let resolved = out.join("config.toml");
    dualpose_data::write_atomically(&resolved, config.resolved_toml()?.as_bytes())
        .with_context(|| format!("writing {}", resolved.display()))?;
    Ok(())
}
