//! Dataset split to training cache: the official per-image and per-instance rules (dataset notes
//! section 9), run in parallel, written in image order so that the cache does not depend on the
//! number of threads.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use dualpose_geometry::datasets::Dataset;
use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::similarity::Similarity;
use dualpose_geometry::symmetry::Symmetry;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::DataError;
use crate::cache::{
    CacheWriter, Manifest, Record, RecordForm, Skipped, fingerprint, read_manifest,
};
use crate::check::{
    FrameChecker, FramePolicy, Layout, OnError, Problem, ProblemKind, Skips, SplitCheck,
};
use crate::instance::{PipelineConfig, instance_pixels, observe, pose_from_coord, targets};
use crate::models::{CacheModel, CacheModels, write_models};
use crate::nocs::{
    BACKGROUND_ID, Frame, FramePaths, ModelRef, Style, read_label, read_model_extents,
};

mod instance_level;

use instance_level::{ModelBoxes, prepare_linemod_image, prepare_ycb_image};

/// Where the ground-truth pose of an instance comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseSource {
    /// RANSAC-Umeyama of the coordinate map against the depth points (the official pipeline).
    Coord,
    /// The SPD `_label.pkl` next to the frame.
    Labels,
}

impl std::str::FromStr for PoseSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "coord" => Ok(Self::Coord),
            "labels" => Ok(Self::Labels),
            other => Err(format!(
                "unknown pose source `{other}` (expected coord or labels)"
            )),
        }
    }
}

/// Which dataset a job reads, with the files a YCB-Video job reads its objects from (the
/// dataset's facts are the catalogue's, [`DatasetKind::dataset`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum DatasetKind {
    /// NOCS CAMERA / REAL275 (and the synthetic datasets): `style`, `pose_source` and
    /// `composed_depth` apply.
    Nocs,
    /// YCB-Video: images are frame prefixes relative to the root (`data/0048/000001`) or to
    /// its `data/` folder (`0048/000001`, as `image_sets/*.txt`).
    Ycb {
        /// `classes.txt`, relative to the root.
        classes: PathBuf,
        /// The folder of `<class>/points.xyz`, relative to the root.
        models: PathBuf,
    },
    /// LineMOD (DenseFusion layout): images are `<object>/<frame>` (`01/0004`).
    Linemod,
}

impl DatasetKind {
    /// The dataset of the catalogue it reads.
    pub fn dataset(&self) -> Dataset {
        match self {
            Self::Nocs => Dataset::Nocs,
            Self::Ycb { .. } => Dataset::Ycb,
            Self::Linemod => Dataset::Linemod,
        }
    }
}

/// What to prepare.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PrepareJob {
    /// The data root (NOCS: holding `CAMERA/` or `Real/` and `obj_models/`).
    pub root: PathBuf,
    /// Dataset family.
    pub dataset: DatasetKind,
    /// Frame prefixes: NOCS relative to the style folder (`train/00000/0000`), YCB relative to the
    /// root, LineMOD `<object>/<frame>`.
    pub images: Vec<String>,
    /// Dataset conventions.
    #[serde(serialize_with = "display")]
    pub style: Style,
    /// Ground-truth pose source.
    pub pose_source: PoseSource,
    /// Instance pipeline settings.
    pub pipeline: PipelineSettings,
    /// Read CAMERA's composed depth (`camera_full_depths/`) instead of the object-only depth.
    pub composed_depth: bool,
    /// Seed of the sampling and RANSAC generators (one stream per image).
    pub seed: u64,
    /// Records per shard.
    pub shard_records: usize,
    /// How records store their values (`data.cache_form`; the exact form is left out of the
    /// fingerprint, so caches made before the compact form existed stay up to date).
    #[serde(skip_serializing_if = "RecordForm::is_exact")]
    pub form: RecordForm,
    /// Worker threads (not part of the fingerprint: the output does not depend on it).
    #[serde(skip)]
    pub threads: usize,
    /// What to do with a frame that cannot be read (not part of the fingerprint: a cache that
    /// left frames out is rebuilt under `stop`).
    #[serde(skip)]
    pub policy: FramePolicy,
}

impl SplitCheck {
    /// The check of the frames a preparation job reads (here, beside the job, so that the
    /// check does not depend on the preparation).
    pub fn of_job(name: &str, job: &PrepareJob) -> Self {
        let layout = match &job.dataset {
            DatasetKind::Nocs => Layout::Nocs {
                style: job.style,
                composed_depth: job.composed_depth,
                labels: job.pose_source == PoseSource::Labels,
            },
            DatasetKind::Ycb { classes, models } => Layout::Ycb {
                classes: classes.clone(),
                models: models.clone(),
                posecnn: None,
            },
            DatasetKind::Linemod => Layout::Linemod { segnet: false },
        };
        Self {
            name: name.to_string(),
            root: job.root.clone(),
            frames: job.images.clone(),
            layout,
        }
    }
}

/// The revision of the preparation's semantics, raised whenever the same inputs would give
/// different records (2: float32 binning, CAMERA extents as in `bbox.txt`, the official
/// oversized-box rule, degenerate symmetric instances skipped; 3: instance-level symmetric
/// objects' rotation targets canonicalised by their model's symmetry, `models.json`; 4: each
/// record holds its points' colours).
pub const PIPELINE_REVISION: u32 = 4;

/// Serializable copy of [`PipelineConfig`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct PipelineSettings {
    /// Grid size.
    pub grid: usize,
    /// Points per instance.
    pub n_points: usize,
    /// Minimum pixels per instance.
    pub min_points: usize,
}

impl From<PipelineSettings> for PipelineConfig {
    fn from(s: PipelineSettings) -> Self {
        Self {
            grid: s.grid,
            n_points: s.n_points,
            min_points: s.min_points,
        }
    }
}

fn display<S: serde::Serializer, T: std::fmt::Display>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&v.to_string())
}

impl PrepareJob {
    /// The folder of the style under the root (`CAMERA` or `Real`).
    pub fn style_root(&self) -> PathBuf {
        self.root.join(match self.style {
            Style::Camera => "CAMERA",
            Style::Real => "Real",
        })
    }

    /// The fingerprint stored in the manifest: equal fingerprints mean an equal cache. It
    /// includes [`PIPELINE_REVISION`], so caches made by an older preparation are rebuilt.
    pub fn fingerprint(&self) -> String {
        let settings = serde_json::to_string(self).unwrap_or_default();
        fingerprint(format!("{PIPELINE_REVISION}:{settings}").as_bytes())
    }
}

/// Box extents of models, read once per model: CAMERA's `bbox.txt` as it is (`row 0 - row 1`,
/// as the official code; the models are meant to have a unit diagonal, and one that has not is
/// noted in `warnings`), REAL's extents normalised to a unit diagonal.
struct Extents {
    models: PathBuf,
    known: Mutex<HashMap<String, Option<Vector3<f64>>>>,
    warnings: Mutex<Vec<String>>,
}

/// How far a CAMERA box diagonal may be from 1 before it is noted.
const UNIT_DIAGONAL_TOLERANCE: f64 = 1e-3;

impl Extents {
    fn lookup(&self, model: &ModelRef) -> Option<Vector3<f64>> {
        let key = format!("{model:?}");
        if let Ok(known) = self.known.lock()
            && let Some(found) = known.get(&key)
        {
            return *found;
        }
        let found = match read_model_extents(&self.models, model) {
            Ok((path, extents)) => {
                if matches!(model, ModelRef::Camera { .. })
                    && (extents.norm() - 1.0).abs() > UNIT_DIAGONAL_TOLERANCE
                    && let Ok(mut warnings) = self.warnings.lock()
                {
                    warnings.push(format!(
                        "{}: box diagonal {:.6}, not 1 (used as it is, as the official code)",
                        path.display(),
                        extents.norm()
                    ));
                }
                Some(extents)
            }
            Err(_) => None,
        };
        if let Ok(mut known) = self.known.lock() {
            known.insert(key, found);
        }
        found
    }
}

/// The records of one image and what was skipped.
struct ImageOutcome {
    records: Vec<Record>,
    skipped: Skipped,
}

fn prepare_image(
    job: &PrepareJob,
    extents: &Extents,
    boxes: &ModelBoxes,
    index: usize,
) -> Result<ImageOutcome, DataError> {
    match &job.dataset {
        DatasetKind::Nocs => prepare_nocs_image(job, extents, index),
        DatasetKind::Ycb { .. } => prepare_ycb_image(job, boxes, index),
        DatasetKind::Linemod => prepare_linemod_image(job, boxes, index),
    }
}

fn prepare_nocs_image(
    job: &PrepareJob,
    extents: &Extents,
    index: usize,
) -> Result<ImageOutcome, DataError> {
    let mut skipped = Skipped::default();
    let mut paths = FramePaths::new(&job.style_root().join(&job.images[index]));
    if job.composed_depth {
        paths = paths.with_composed_depth(&job.root, &job.images[index]);
    }
    if !paths.complete() {
        skipped.incomplete_images = 1;
        return Ok(ImageOutcome {
            records: Vec::new(),
            skipped,
        });
    }
    let frame = Frame::read(&paths)?;
    let image = NocsImage {
        labels: match job.pose_source {
            PoseSource::Labels => Some(read_label(&paths.label)?),
            PoseSource::Coord => None,
        },
        intrinsics: job.style.intrinsics(),
        config: PipelineConfig::from(job.pipeline),
        index,
        frame,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(job.seed);
    rng.set_stream(index as u64);
    let boxes = instance_boxes(&image.frame);
    let mut records = Vec::new();
    let mut oversized = false;
    for entry in &image.frame.meta {
        if !entry.is_trained_on(job.style) {
            skipped.excluded += 1;
            continue;
        }
        let Some(b) = boxes.get(&entry.instance_id) else {
            skipped.not_in_mask += 1;
            continue;
        };
        if is_oversized(b) {
            oversized = true;
            break;
        }
        let Some(unit) = extents.lookup(&entry.model) else {
            skipped.missing_model += 1;
            continue;
        };
        records.extend(image.record(entry, &unit, &mut skipped, &mut rng));
    }
    if oversized {
        skipped = Skipped {
            oversized_images: 1,
            ..Skipped::default()
        };
        records.clear();
    } else if records.is_empty() {
        skipped.empty_images = 1;
    }
    Ok(ImageOutcome { records, skipped })
}

/// The box `[top, left, bottom, right]` of every instance id in the mask.
fn instance_boxes(frame: &Frame) -> HashMap<u8, [usize; 4]> {
    let w = frame.width();
    let mut boxes: HashMap<u8, [usize; 4]> = HashMap::new();
    for (i, &id) in frame.mask.ids.iter().enumerate() {
        if id == BACKGROUND_ID {
            continue;
        }
        let (y, x) = (i / w, i % w);
        let b = boxes.entry(id).or_insert([y, x, y, x]);
        *b = [b[0].min(y), b[1].min(x), b[2].max(y), b[3].max(x)];
    }
    boxes
}

/// One NOCS image being prepared.
struct NocsImage {
    frame: Frame,
    /// The SPD labels, when the poses come from them.
    labels: Option<Vec<crate::nocs::LabelInstance>>,
    intrinsics: dualpose_geometry::camera::Intrinsics,
    config: PipelineConfig,
    /// The image's index in the job.
    index: usize,
}

impl NocsImage {
    /// The record of the instance of `entry` (model extents `unit`), or `None` with the reason
    /// counted in `skipped`.
    fn record(
        &self,
        entry: &crate::nocs::MetaEntry,
        unit: &Vector3<f64>,
        skipped: &mut Skipped,
        rng: &mut ChaCha8Rng,
    ) -> Option<Record> {
        let pixels = instance_pixels(&self.frame, entry.instance_id, &self.intrinsics);
        let Ok(observed) = observe(&pixels, &self.config, rng) else {
            skipped.too_few_points += 1;
            return None;
        };
        let pose = match &self.labels {
            Some(labels) => labels
                .iter()
                .find(|l| l.instance_id == i64::from(entry.instance_id))
                .map(|l| Similarity {
                    scale: l.scale,
                    rotation: l.rotation,
                    translation: l.translation,
                }),
            None => pose_from_coord(&pixels, rng).ok().map(|a| a.similarity),
        };
        let Some(pose) = pose else {
            skipped.no_alignment += 1;
            return None;
        };
        let symmetry = Symmetry::nocs(Dataset::Nocs.is_symmetric(u32::from(entry.class_id)));
        let Some(t) = targets(&pose, unit, &symmetry, &observed.centroid) else {
            skipped.degenerate_symmetry += 1;
            return None;
        };
        Some(Record {
            class_id: entry.class_id,
            instance_id: entry.instance_id,
            image: self.index as u32,
            observed,
            targets: Some(t),
        })
    }
}

/// The missing files of the incomplete frame `index` (one missing entry when it has none).
fn missing_files(checker: &FrameChecker, index: usize) -> Vec<Problem> {
    let mut found = checker.problems(index);
    found.retain(|p| matches!(p.kind, ProblemKind::MissingEntry | ProblemKind::MissingFile));
    found
}

/// The problem that made frame `index` unreadable: the check's finding about the file the
/// reader named, else the reader's own error.
fn unreadable_frame(
    checker: &FrameChecker,
    job: &PrepareJob,
    index: usize,
    error: &DataError,
) -> Problem {
    let found = checker.problems(index);
    found
        .into_iter()
        .find(|p| p.path == error.path())
        .unwrap_or_else(|| Problem {
            kind: match error {
                DataError::Missing { .. } => ProblemKind::MissingFile,
                _ => ProblemKind::Unreadable,
            },
            frame: job.images[index].clone(),
            path: error.path().to_path_buf(),
            message: error.message(),
        })
}

/// Whether an instance box `[y_min, x_min, y_max, x_max]` (inclusive pixel bounds) drops its
/// image: the official `x2 - x1 > 600 or y2 - y1 > 440` with exclusive `x2 = x_max + 1`,
/// `y2 = y_max + 1` (an object spanning nearly the whole image is a CAMERA rendering error).
pub fn is_oversized(b: &[usize; 4]) -> bool {
    b[3] + 1 - b[1] > 600 || b[2] + 1 - b[0] > 440
}

/// Result of [`prepare`].
#[derive(Debug, Clone, PartialEq)]
pub enum Prepared {
    /// A complete cache with the same fingerprint already existed; nothing was written.
    UpToDate(Manifest),
    /// The cache was (re)built.
    Built(Manifest),
}

impl Prepared {
    /// The manifest either way.
    pub fn manifest(&self) -> &Manifest {
        match self {
            Self::UpToDate(m) | Self::Built(m) => m,
        }
    }
}

/// Why the cache in a folder must be (re)built.
#[derive(Debug)]
pub enum Stale {
    /// The folder has no manifest: no cache yet, or its preparation was interrupted.
    Missing,
    /// It was prepared with other settings or data (another fingerprint).
    Settings,
    /// It left `frames` unreadable frames out and `on_error` is `"stop"`.
    LeftOut {
        /// Frames left out.
        frames: usize,
    },
    /// A shard is missing, cut short or disagrees with the manifest (the error names it).
    Damaged(DataError),
}

impl std::fmt::Display for Stale {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stale::Missing => write!(f, "no complete cache there yet"),
            Stale::Settings => write!(f, "it was prepared with other settings or data"),
            Stale::LeftOut { frames } => write!(
                f,
                "it left {frames} unreadable frames out, and data.on_error is \"stop\""
            ),
            Stale::Damaged(e) => write!(f, "{e}"),
        }
    }
}

/// What [`freshness`] finds in a cache folder.
#[derive(Debug)]
pub enum Freshness {
    /// A complete cache of the job: its manifest.
    UpToDate(Box<Manifest>),
    /// It must be (re)built, and why.
    Stale(Stale),
}

/// Whether the cache in `out` is a complete, undamaged cache of `job` (what [`prepare`] checks
/// before building): callers say why before an expensive rebuild.
pub fn freshness(job: &PrepareJob, out: &Path) -> Result<Freshness, DataError> {
    let Some(existing) = read_manifest(out)? else {
        return Ok(Freshness::Stale(Stale::Missing));
    };
    if existing.config_hash != job.fingerprint() {
        return Ok(Freshness::Stale(Stale::Settings));
    }
    if !existing.unreadable.is_empty() && job.policy.on_error != OnError::Skip {
        let frames = existing.unreadable.len();
        return Ok(Freshness::Stale(Stale::LeftOut { frames }));
    }
    Ok(match crate::cache::Cache::open(out) {
        Ok(_) => Freshness::UpToDate(Box::new(existing)),
        Err(e) => Freshness::Stale(Stale::Damaged(e)),
    })
}

/// Builds the cache of `job` in `out`, unless a complete cache with the same fingerprint is
/// there (and, under `on_error = "stop"`, left no frame out). A folder without a manifest (an
/// interrupted run) is rebuilt. `progress(done, total)` is called after each image.
///
/// A frame that cannot be read stops preparation with its error under `on_error = "stop"`;
/// under `"skip"` it is left out and listed in the manifest's `unreadable` with the kind of its
/// problem, until more than `max_skipped` are.
pub fn prepare(
    job: &PrepareJob,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Prepared, DataError> {
    match freshness(job, out)? {
        Freshness::UpToDate(existing) => Ok(Prepared::UpToDate(*existing)),
        Freshness::Stale(_) => build(job, out, progress),
    }
}

/// Builds the cache of `job` in `out` whatever is there (what [`prepare`] does once
/// [`freshness`] found it stale), replacing it.
pub fn build(
    job: &PrepareJob,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Prepared, DataError> {
    let extents = Extents {
        models: job.root.join("obj_models"),
        known: Mutex::new(HashMap::new()),
        warnings: Mutex::new(Vec::new()),
    };
    let classes = match &job.dataset {
        DatasetKind::Ycb { classes, .. } => crate::ycb::read_classes(&job.root.join(classes))?,
        _ => Vec::new(),
    };
    let boxes = ModelBoxes::new(classes, job.seed);
    let config = PipelineConfig::from(job.pipeline);
    let mut writer = CacheWriter::create(out, config.grid, config.n_points, job.shard_records)?
        .with_form(job.form);
    let total = job.images.len();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(job.threads.max(1))
        .build()
        .map_err(|e| DataError::format(out, format!("starting {} threads: {e}", job.threads)))?;
    // Images in windows of a few per thread: a window is computed in parallel while the previous
    // one is written in image order, so memory stays flat and the output does not depend on the
    // thread count (each image has its own random stream).
    let window = 4 * job.threads.max(1);
    let compute = |range: std::ops::Range<usize>| -> Vec<Result<ImageOutcome, DataError>> {
        range
            .into_par_iter()
            .map(|index| prepare_image(job, &extents, &boxes, index))
            .collect()
    };
    let mut skipped = Skipped::default();
    let split = SplitCheck::of_job("", job);
    let checker = FrameChecker::new(&split);
    let mut skips = Skips::new(job.policy, total, &job.root);
    let mut incomplete = Vec::new();
    let mut write = |start: usize, outcomes: Vec<Result<ImageOutcome, DataError>>| {
        for (k, outcome) in outcomes.into_iter().enumerate() {
            match outcome {
                Ok(o) => {
                    if o.skipped.incomplete_images > 0 {
                        incomplete.extend(missing_files(&checker, start + k));
                    }
                    skipped.add(&o.skipped);
                    o.records.iter().try_for_each(|r| writer.push(r))?;
                }
                Err(e) if skips.skipping() => {
                    skips.leave_out(unreadable_frame(&checker, job, start + k, &e))?;
                }
                Err(e) => return Err(e),
            }
            progress(start + k + 1, total);
        }
        Ok::<(), DataError>(())
    };
    pool.install(|| in_windows(total, window, compute, &mut write))?;
    // Threads looking up the same new model at once may each note it: keep one of each.
    let warnings = [extents.warnings, boxes.warnings]
        .into_iter()
        .flat_map(|w| w.into_inner().unwrap_or_default())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let manifest = Manifest {
        skipped,
        incomplete,
        unreadable: skips.into_left_out(),
        warnings,
        ..job_manifest(job)
    };
    // The models go before the manifest, which marks the cache complete.
    write_models(out, &boxes.models.into_inner().unwrap_or_default())?;
    writer.finish(manifest).map(Prepared::Built)
}

/// The manifest of `job` before its counts: what it read and how (the writer fills in the
/// shards and the record layout).
fn job_manifest(job: &PrepareJob) -> Manifest {
    Manifest {
        format: 0,
        config_hash: job.fingerprint(),
        grid: 0,
        n_points: 0,
        record_bytes: 0,
        record_form: Default::default(),
        shards: Vec::new(),
        images: job.images.clone(),
        classes: Vec::new(),
        skipped: Skipped::default(),
        incomplete: Vec::new(),
        unreadable: Vec::new(),
        warnings: Vec::new(),
        source: serde_json::json!({
            "root": job.root.display().to_string(),
            "style": job.style.to_string(),
            "pose_source": job.pose_source,
            "seed": job.seed,
        }),
    }
}

/// Runs `compute` over `0..total` in windows of `window` and hands each window to `write` in
/// order, computing the next window while the previous one is written.
fn in_windows<T: Send>(
    total: usize,
    window: usize,
    compute: impl Fn(std::ops::Range<usize>) -> Vec<T> + Sync,
    write: &mut (impl FnMut(usize, Vec<T>) -> Result<(), DataError> + Send),
) -> Result<(), DataError> {
    let mut current = compute(0..window.min(total));
    let mut start = 0;
    while start < total {
        let next = (start + window).min(total);
        let upcoming = next..(next + window).min(total);
        let (computed, written) = rayon::join(|| compute(upcoming), || write(start, current));
        written?;
        current = computed;
        start = next;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::is_oversized;

    #[test]
    fn oversized_boxes_follow_the_official_exclusive_bounds() {
        // 600 columns wide (x 10..=609) stays; 601 (x 10..=610) drops the image.
        assert!(!is_oversized(&[0, 10, 100, 609]));
        assert!(is_oversized(&[0, 10, 100, 610]));
        // 440 rows tall stays, 441 drops it.
        assert!(!is_oversized(&[20, 0, 459, 100]));
        assert!(is_oversized(&[20, 0, 460, 100]));
    }
}
