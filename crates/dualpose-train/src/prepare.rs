//! Preparation planning: from the configuration's dataset sections to the data crate's
//! [`PrepareJob`]s and caches (generating the synthetic dataset first when the configuration
//! asks for one that is missing).

use std::path::{Path, PathBuf};
use std::time::Instant;

use dualpose_data::cache::Cache;
use dualpose_data::check::{OnError, tally};
use dualpose_data::nocs::read_image_list;
use dualpose_data::prepare::{
    DatasetKind, Freshness, PipelineSettings, PrepareJob, Prepared, Stale, build, freshness,
};
use dualpose_geometry::datasets::{Dataset, nocs::class_name};

use crate::config::{Config, LinemodSplit, SourceSection};
use crate::error::{Context, Result, TrainError, fail};
use crate::progress::Progress;

/// Generates `[data.synthesize]` when its folder has no `synth.json` yet.
pub(crate) fn ensure_synthetic(config: &Config, progress: &dyn Progress) -> Result<()> {
    let Some(s) = &config.data.synthesize else {
        return Ok(());
    };
    if s.root.join("synth.json").is_file() {
        return Ok(());
    }
    if s.root.exists() && std::fs::read_dir(&s.root).is_ok_and(|mut d| d.next().is_some()) {
        return Err(TrainError::WouldOverwrite {
            dir: s.root.clone(),
            message: format!(
                "{} exists without synth.json (an interrupted generation?); remove it to regenerate",
                s.root.display()
            ),
        });
    }
    generate(s, config.workers(), progress)
}

/// Generates the dataset of `s` (with the `synth` feature).
#[cfg(feature = "synth")]
fn generate(
    s: &dualpose_data::synthesize::SynthSettings,
    workers: usize,
    progress: &dyn Progress,
) -> Result<()> {
    progress.note(&format!(
        "generating {} {} images into {}",
        s.images,
        s.style,
        s.root.display()
    ));
    let synth = dualpose_synth::SynthConfig::from_settings(s, workers);
    let task = progress.task("synth", "images");
    let summary =
        dualpose_synth::generate_style(s.style, &synth, &s.root, &|d, t| task.update(d, t, ""))
            .with_context(|| format!("generating {}", s.root.display()))?;
    progress.note(&format!(
        "generated {} images in {:.1} s",
        summary.images(),
        summary.seconds()
    ));
    Ok(())
}

/// Without the `synth` feature a missing generated dataset is an error that says so.
#[cfg(not(feature = "synth"))]
fn generate(
    s: &dualpose_data::synthesize::SynthSettings,
    _workers: usize,
    _progress: &dyn Progress,
) -> Result<()> {
    fail!(Config["data.synthesize"];
        "{} has no synth.json and this build of dualpose-train has no dataset generator (enable its `synth` feature, or generate it with `dualpose synth`)",
        s.root.display()
    )
}

/// The cache folders of the training sources and of the validation split under `out`.
pub(crate) fn cache_dirs(config: &Config, out: &Path) -> (Vec<PathBuf>, Option<PathBuf>) {
    let train = (0..config.data.train.len())
        .map(|k| out.join(format!("train-{k}")))
        .collect();
    let val = config.data.val.as_ref().map(|_| out.join("val"));
    (train, val)
}

/// The object models of `config`'s caches (`models.json`): its training caches', then its
/// validation cache's; a class in several keeps the first. None for NOCS sources.
pub(crate) fn cache_models(config: &Config) -> Result<dualpose_data::models::CacheModels> {
    let (mut dirs, val) = cache_dirs(config, &config.data.cache_dir);
    dirs.extend(val);
    let mut found = dualpose_data::models::CacheModels::default();
    for dir in &dirs {
        for (class, model) in dualpose_data::models::read_models(dir)?.models {
            found.models.entry(class).or_insert(model);
        }
    }
    Ok(found)
}

/// The frames of a source, as the data crate's preparation names them.
fn frames_and_kind(source: &SourceSection) -> Result<(DatasetKind, Vec<String>)> {
    match source {
        SourceSection::Ycb(s) => {
            let list = s.root.join(&s.list);
            let images = read_image_list(&list)
                .with_context(|| format!("reading the frame list {}", list.display()))?;
            let dataset = DatasetKind::Ycb {
                classes: s.classes.clone(),
                models: s.models.clone(),
            };
            Ok((dataset, images))
        }
        SourceSection::Linemod(s) => Ok((
            DatasetKind::Linemod,
            linemod_frames(&s.root, &s.objects, s.list)?,
        )),
        SourceSection::Nocs(s) => {
            let style_dir = s.root.join(match s.style {
                dualpose_data::nocs::Style::Camera => "CAMERA",
                dualpose_data::nocs::Style::Real => "Real",
            });
            let list = style_dir.join(&s.list);
            let images = read_image_list(&list)
                .with_context(|| format!("reading the image list {}", list.display()))?;
            Ok((DatasetKind::Nocs, images))
        }
    }
}

/// The frames `<object>/<frame>` of a LineMOD split: each object's list (`objects` empty: the
/// 13 evaluated objects).
pub(crate) fn linemod_frames(
    root: &Path,
    objects: &[u32],
    list: LinemodSplit,
) -> Result<Vec<String>> {
    let objects = if objects.is_empty() {
        dualpose_geometry::datasets::linemod::OBJECTS.to_vec()
    } else {
        objects.to_vec()
    };
    let mut images = Vec::new();
    for obj in objects {
        let path = dualpose_data::linemod::object_dir(root, obj).join(list.file_name());
        let frames = dualpose_data::linemod::read_frame_list(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        images.extend(frames.into_iter().map(|f| format!("{obj:02}/{f:04}")));
    }
    Ok(images)
}

/// The preparation job of one source.
pub(crate) fn job(config: &Config, source: &SourceSection) -> Result<PrepareJob> {
    let (grid, n_points) = config.cache_shape();
    let (dataset, images) = frames_and_kind(source)?;
    // Only NOCS sources have conventions and a pose source; the others keep the defaults (which
    // are part of every cache's fingerprint).
    let (style, pose_source, composed_depth) = match source {
        SourceSection::Nocs(s) => (s.style, s.pose_source, s.composed_depth),
        _ => (
            dualpose_data::nocs::Style::Camera,
            dualpose_data::prepare::PoseSource::Coord,
            false,
        ),
    };
    Ok(PrepareJob {
        root: source.root().to_path_buf(),
        dataset,
        images,
        style,
        pose_source,
        composed_depth,
        pipeline: PipelineSettings {
            grid,
            n_points,
            min_points: config.data.min_points,
        },
        seed: config.data.seed,
        shard_records: config.data.shard_records,
        threads: config.workers(),
        policy: config.data.frame_policy(),
        form: config.data.cache_form,
    })
}

/// The caches of a configuration, once prepared.
#[derive(Debug, Clone, PartialEq)]
pub struct PreparedCaches {
    /// One folder per training source.
    pub train: Vec<PathBuf>,
    /// The validation cache, when `[data.val]` is set.
    pub val: Option<PathBuf>,
}

/// Prepares every cache of the configuration under `out` (skipping up-to-date ones), with a
/// summary note per cache.
pub fn prepare_all(config: &Config, out: &Path, progress: &dyn Progress) -> Result<PreparedCaches> {
    ensure_synthetic(config, progress)?;
    if config.data.train.is_empty() {
        fail!(Config["data.train"];"the configuration lists no training source ([[data.train]])");
    }
    let (train_dirs, val_dir) = cache_dirs(config, out);
    let mut work: Vec<(&SourceSection, &PathBuf)> =
        config.data.train.iter().zip(&train_dirs).collect();
    if let (Some(val), Some(dir)) = (&config.data.val, &val_dir) {
        work.push((val, dir));
    }
    for (source, dir) in work {
        let job = job(config, source)?;
        let fresh = freshness(&job, dir)?;
        if let Freshness::Stale(why) = &fresh
            && !matches!(why, Stale::Missing)
        {
            progress.note(&format!("{}: rebuilding the cache: {why}", dir.display()));
        }
        let start = Instant::now();
        let task = progress.task(&format!("prepare {}", dir.display()), "images");
        let result = match fresh {
            Freshness::UpToDate(existing) => Ok(Prepared::UpToDate(*existing)),
            Freshness::Stale(_) => build(&job, dir, &|d, t| task.update(d, t, "")),
        };
        let result = result.with_context(|| {
            format!(
                "preparing {} into {}{}",
                source.root().join(source.list_name()).display(),
                dir.display(),
                if job.policy.on_error == OnError::Stop {
                    " (`dualpose check-data` lists every problem of a dataset; data.on_error = \"skip\" leaves unreadable frames out)"
                } else {
                    ""
                }
            )
        })?;
        drop(task);
        let nocs = source.dataset() == Dataset::Nocs;
        progress.note(&summary(dir, &result, start.elapsed().as_secs_f64(), nocs));
    }
    Ok(PreparedCaches {
        train: train_dirs,
        val: val_dir,
    })
}

/// The lines `dualpose prepare` prints about one cache.
fn summary(dir: &Path, result: &Prepared, seconds: f64, nocs: bool) -> String {
    let m = result.manifest();
    let per_class: Vec<String> = m
        .classes
        .iter()
        .enumerate()
        .filter(|(_, n)| **n > 0)
        .map(|(c, n)| match (nocs, class_name(c as i64)) {
            (true, Some(name)) => format!("{name} {n}"),
            _ => format!("class {c}: {n}"),
        })
        .collect();
    let head = match result {
        Prepared::UpToDate(_) => format!("{}: up to date, {} instances", dir.display(), m.len()),
        Prepared::Built(_) => format!(
            "{}: {} instances from {} images in {seconds:.1} s ({:.1} instances/s; {})",
            dir.display(),
            m.len(),
            m.images.len(),
            m.len() as f64 / seconds.max(1e-9),
            per_class.join(", ")
        ),
    };
    let s = &m.skipped;
    let mut summary = format!(
        "{head}\n  skipped: {} incomplete, {} oversized and {} empty images; instances: {} too few points, {} no alignment, {} missing model, {} not in mask, {} excluded, {} degenerate symmetric",
        s.incomplete_images,
        s.oversized_images,
        s.empty_images,
        s.too_few_points,
        s.no_alignment,
        s.missing_model,
        s.not_in_mask,
        s.excluded,
        s.degenerate_symmetry
    );
    let manifest = dualpose_data::cache::manifest_path(dir);
    for (problems, what) in [
        (
            &m.incomplete,
            "incomplete frames left out, as the official preparation does",
        ),
        (
            &m.unreadable,
            "frames left out that could not be read (data.on_error = \"skip\")",
        ),
    ] {
        if problems.is_empty() {
            continue;
        }
        summary.push_str(&format!(
            "\n  {} {what}; all listed in {}:",
            problems.len(),
            manifest.display()
        ));
        for kind in tally(problems.iter().cloned()) {
            summary.push_str(&format!("\n    {}: {}", kind.kind, kind.count));
            for problem in &kind.first {
                summary.push_str(&format!("\n      {problem}"));
            }
        }
    }
    for warning in &m.warnings {
        summary.push_str(&format!("\n  warning: {warning}"));
    }
    summary
}

/// Checks every shard of the caches against their checksums (`dualpose prepare --verify`);
/// returns the number of records checked. The error names the first corrupted shard.
pub fn verify_caches(caches: &PreparedCaches, progress: &dyn Progress) -> Result<usize> {
    let dirs: Vec<&PathBuf> = caches.train.iter().chain(caches.val.iter()).collect();
    let task = progress.task("verify", "caches");
    let mut records = 0;
    for (k, dir) in dirs.iter().enumerate() {
        let cache = Cache::open(dir)?;
        cache.verify()?;
        records += cache.len();
        task.update(k + 1, dirs.len(), "");
    }
    Ok(records)
}
