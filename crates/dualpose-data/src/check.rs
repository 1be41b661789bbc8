//! A dataset read once, cheaply, before a long run: every file a split names is opened, PNGs
//! are walked chunk by chunk with their checksums (masks decoded), meta files and annotations
//! parsed and models looked up, and each problem is reported with its kind and file.
//!
//! [`check_split`] runs a [`SplitCheck`] in parallel and gives a [`SplitReport`];
//! [`FrameChecker`] checks one frame, which is also how preparation classifies a frame it could
//! not read when `data.on_error = "skip"`.

mod frames;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::DataError;
use crate::nocs::Style;

pub use crate::problem::{Problem, ProblemKind};
pub use frames::FrameChecker;

/// What reading a split does with a frame that cannot be read (`data.on_error`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnError {
    /// Stop at the first such frame, naming its file.
    #[default]
    Stop,
    /// Leave it out, count it by kind and go on, up to [`SkipLimit`].
    Skip,
}

/// The most frames `on_error = "skip"` may leave out of a split (`data.max_skipped`): a count
/// (`max_skipped = 100`) or a fraction of the split's frames (`max_skipped = 0.01`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum SkipLimit {
    /// At most this many frames.
    Count(usize),
    /// At most this fraction of the frames (0 to 1), rounded down.
    Fraction(f64),
}

impl Default for SkipLimit {
    /// One frame in a hundred.
    fn default() -> Self {
        Self::Fraction(0.01)
    }
}

impl<'de> Deserialize<'de> for SkipLimit {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Limit;
        impl serde::de::Visitor<'_> for Limit {
            type Value = SkipLimit;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a whole count of frames (100) or a fraction in 0 to 1 (0.01)")
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<SkipLimit, E> {
                usize::try_from(v)
                    .map(SkipLimit::Count)
                    .map_err(|_| E::custom(format!("{v} frames is too many")))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<SkipLimit, E> {
                u64::try_from(v)
                    .map_err(|_| E::custom(format!("{v}: a count of frames cannot be negative")))
                    .and_then(|v| self.visit_u64(v))
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<SkipLimit, E> {
                if (0.0..=1.0).contains(&v) {
                    Ok(SkipLimit::Fraction(v))
                } else {
                    Err(E::custom(format!(
                        "{v}: a fraction must be in 0 to 1 (or give a whole count)"
                    )))
                }
            }
        }
        d.deserialize_any(Limit)
    }
}

impl SkipLimit {
    /// The most frames of a split of `total` that may be left out.
    pub fn frames(self, total: usize) -> usize {
        match self {
            Self::Count(n) => n,
            Self::Fraction(f) => (f.clamp(0.0, 1.0) * total as f64).floor() as usize,
        }
    }

    /// An error naming the value when it is not a count or a fraction in 0 to 1.
    pub fn validate(self) -> Result<(), String> {
        match self {
            Self::Fraction(f) if !(0.0..=1.0).contains(&f) => Err(format!(
                "data.max_skipped = {f}: a fraction must be in 0 to 1 (or give a whole count)"
            )),
            _ => Ok(()),
        }
    }
}

impl std::fmt::Display for SkipLimit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Count(n) => write!(f, "{n} frames"),
            Self::Fraction(x) => write!(f, "{x} of the frames"),
        }
    }
}

/// The policy for frames that cannot be read: `data.on_error` with its `data.max_skipped`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FramePolicy {
    /// Stop or skip.
    pub on_error: OnError,
    /// The most frames skipping may leave out.
    pub max_skipped: SkipLimit,
}

/// Frames left out of a split under [`FramePolicy`], refusing more than its limit allows.
#[derive(Debug)]
pub struct Skips {
    policy: FramePolicy,
    limit: usize,
    root: PathBuf,
    left_out: Vec<Problem>,
}

impl Skips {
    /// No frame left out yet, of a split of `total` frames under `root`.
    pub fn new(policy: FramePolicy, total: usize, root: &Path) -> Self {
        Self {
            policy,
            limit: policy.max_skipped.frames(total),
            root: root.to_path_buf(),
            left_out: Vec::new(),
        }
    }

    /// Whether frames that cannot be read are left out (`on_error = "skip"`).
    pub fn skipping(&self) -> bool {
        self.policy.on_error == OnError::Skip
    }

    /// Notes a frame left out for `problem`; an error listing them when that makes more than
    /// the limit.
    pub fn leave_out(&mut self, problem: Problem) -> Result<(), DataError> {
        self.left_out.push(problem);
        if self.left_out.len() <= self.limit {
            return Ok(());
        }
        let shown: Vec<String> = tally(self.left_out.iter().cloned())
            .iter()
            .flat_map(|k| k.first.iter().map(move |p| format!("  {}: {p}", k.kind)))
            .collect();
        Err(DataError::TooManyUnreadable {
            path: self.root.clone(),
            count: self.left_out.len(),
            limit: format!("{} ({})", self.policy.max_skipped, self.limit),
            first: shown.join("\n"),
        })
    }

    /// The frames left out so far.
    pub fn left_out(&self) -> &[Problem] {
        &self.left_out
    }

    /// The frames left out, in the order noted.
    pub fn into_left_out(self) -> Vec<Problem> {
        self.left_out
    }
}

/// How a split's frames are laid out on disk.
#[derive(Debug, Clone, PartialEq)]
pub enum Layout {
    /// NOCS training or validation frames: prefixes under the style folder, five files each
    /// (six with SPD labels).
    Nocs {
        /// CAMERA or REAL.
        style: Style,
        /// CAMERA's composed depth instead of the object-only depth.
        composed_depth: bool,
        /// The frames' `_label.pkl` are read (`pose_source = "labels"`).
        labels: bool,
    },
    /// A NOCS test split: the frames are detection pickles, each naming its image.
    NocsDetections,
    /// YCB-Video frames, relative to the root or its `data/`.
    Ycb {
        /// `classes.txt`, relative to the root.
        classes: PathBuf,
        /// The folder of `<class>/points.xyz`, relative to the root.
        models: PathBuf,
        /// PoseCNN's results folder (one `NNNNNN.mat` per frame by list position), relative
        /// to the root, when the split evaluates with them.
        posecnn: Option<PathBuf>,
    },
    /// LineMOD frames `<object>/<frame>`.
    Linemod {
        /// The SegNet masks instead of the ground-truth masks.
        segnet: bool,
    },
}

/// One split to check.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitCheck {
    /// The split's name in the report (`train-0`, `val`, `test`).
    pub name: String,
    /// The data root.
    pub root: PathBuf,
    /// The frames, as the split's list names them (for [`Layout::NocsDetections`], the pickles'
    /// paths).
    pub frames: Vec<String>,
    /// How the frames are laid out.
    pub layout: Layout,
}

/// The problems of one kind in a split: how many, and the first few in frame order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KindCount {
    /// The kind.
    pub kind: ProblemKind,
    /// Problems of this kind.
    pub count: usize,
    /// The first [`EXAMPLES_PER_KIND`] of them.
    pub first: Vec<Problem>,
}

/// Problems listed per kind in a report.
pub const EXAMPLES_PER_KIND: usize = 5;

/// The result of checking one split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitReport {
    /// The split's name.
    pub name: String,
    /// The data root.
    pub root: PathBuf,
    /// Frames checked.
    pub frames: usize,
    /// Files opened.
    pub files: usize,
    /// Frames with at least one problem.
    pub bad_frames: usize,
    /// Seconds the check took.
    pub seconds: f64,
    /// The kinds found, in [`ProblemKind::ALL`] order (empty when the split is clean).
    pub problems: Vec<KindCount>,
}

impl SplitReport {
    /// Whether nothing was found.
    pub fn is_clean(&self) -> bool {
        self.problems.is_empty()
    }

    /// Problems of `kind`.
    pub fn count(&self, kind: ProblemKind) -> usize {
        self.problems
            .iter()
            .find(|k| k.kind == kind)
            .map_or(0, |k| k.count)
    }

    /// A report of a split that could not be set up at all (its list unreadable, say).
    pub fn failed(name: &str, root: &Path, problem: Problem) -> Self {
        Self {
            name: name.to_string(),
            root: root.to_path_buf(),
            frames: 0,
            files: 0,
            bad_frames: 0,
            seconds: 0.0,
            problems: tally(std::iter::once(problem)),
        }
    }
}

/// Counts problems per kind, keeping the first few of each in the order given.
pub fn tally(problems: impl IntoIterator<Item = Problem>) -> Vec<KindCount> {
    let mut kinds: BTreeMap<ProblemKind, KindCount> = BTreeMap::new();
    for problem in problems {
        let entry = kinds.entry(problem.kind).or_insert_with(|| KindCount {
            kind: problem.kind,
            count: 0,
            first: Vec::new(),
        });
        entry.count += 1;
        if entry.first.len() < EXAMPLES_PER_KIND {
            entry.first.push(problem);
        }
    }
    kinds.into_values().collect()
}

impl std::fmt::Display for SplitReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let verdict = if self.is_clean() {
            "no problems".to_string()
        } else {
            format!("{} frames with problems", self.bad_frames)
        };
        write!(
            f,
            "{} ({}): {} frames, {} files in {:.1} s: {verdict}",
            self.name,
            self.root.display(),
            self.frames,
            self.files,
            self.seconds
        )?;
        for kind in &self.problems {
            write!(f, "\n  {}: {}", kind.kind, kind.count)?;
            for problem in &kind.first {
                write!(f, "\n    {problem}")?;
            }
            if kind.count > kind.first.len() {
                write!(f, "\n    ... and {} more", kind.count - kind.first.len())?;
            }
        }
        Ok(())
    }
}

/// Checks every frame of `split` on `threads` threads; `progress(done, total)` is called as
/// frames finish. Problems of the split itself (an unreadable `classes.txt`) are reported with
/// an empty frame.
pub fn check_split(
    split: &SplitCheck,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SplitReport, DataError> {
    let start = Instant::now();
    let checker = FrameChecker::new(split);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| DataError::format(&split.root, format!("starting {threads} threads: {e}")))?;
    let done = AtomicUsize::new(0);
    let total = split.frames.len();
    let outcomes: Vec<frames::FrameCheck> = pool.install(|| {
        (0..total)
            .into_par_iter()
            .map(|index| {
                let outcome = checker.check(index);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                outcome
            })
            .collect()
    });
    let bad_frames = outcomes.iter().filter(|o| !o.problems.is_empty()).count();
    let files = outcomes.iter().map(|o| o.files).sum::<usize>() + checker.setup_files();
    let problems = checker
        .setup_problems()
        .into_iter()
        .chain(outcomes.into_iter().flat_map(|o| o.problems));
    Ok(SplitReport {
        name: split.name.clone(),
        root: split.root.clone(),
        frames: total,
        files,
        bad_frames,
        seconds: start.elapsed().as_secs_f64(),
        problems: tally(problems),
    })
}
