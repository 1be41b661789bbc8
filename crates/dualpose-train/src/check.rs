//! `dualpose check-data`: every split a configuration names, read once before a long run.

use std::path::{Path, PathBuf};

use dualpose_data::check::{Layout, Problem, ProblemKind, SplitCheck, SplitReport, check_split};

use crate::config::{Config, TestSection};
use crate::error::{Result, TrainError};
use crate::prepare::{job, linemod_frames};
use crate::progress::Progress;

/// Which splits of a configuration to check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SplitSelection {
    /// `[[data.train]]`.
    pub train: bool,
    /// `[data.val]`.
    pub val: bool,
    /// `[data.test]`.
    pub test: bool,
}

impl Default for SplitSelection {
    /// Every split.
    fn default() -> Self {
        Self {
            train: true,
            val: true,
            test: true,
        }
    }
}

/// Checks the selected splits of `config`, one report each in the order train, val, test. A
/// split whose list cannot be read gets a report of that one problem; the error is for failures
/// that are not the dataset's (threads that do not start).
pub fn check_data(
    config: &Config,
    selection: SplitSelection,
    progress: &dyn Progress,
) -> Result<Vec<SplitReport>> {
    let mut splits: Vec<(String, PathBuf, Result<SplitCheck>)> = Vec::new();
    if selection.train {
        for (k, source) in config.data.train.iter().enumerate() {
            let name = format!("train-{k}");
            let check = job(config, source).map(|j| SplitCheck::of_job(&name, &j));
            splits.push((name, source.root().to_path_buf(), check));
        }
    }
    if selection.val
        && let Some(val) = &config.data.val
    {
        let check = job(config, val).map(|j| SplitCheck::of_job("val", &j));
        splits.push(("val".into(), val.root().to_path_buf(), check));
    }
    if selection.test
        && let Some(test) = &config.data.test
    {
        let root = test_root(test).to_path_buf();
        splits.push(("test".into(), root, test_check(test)));
    }
    let mut reports = Vec::new();
    for (name, root, check) in splits {
        let report = match check {
            Ok(split) => {
                let task = progress.task(&format!("check {name}"), "frames");
                check_split(&split, config.workers(), &|d, t| task.update(d, t, ""))?
            }
            Err(e) => SplitReport::failed(&name, &root, problem_of(&e, "", &root)),
        };
        reports.push(report);
    }
    Ok(reports)
}

/// The problem `error` is, as a problem of `frame` (empty: of the split itself): the data
/// error under it, naming its file, else the whole message about `path`.
pub(crate) fn problem_of(error: &TrainError, frame: &str, path: &Path) -> Problem {
    let (kind, path, message) = match error.root() {
        TrainError::Data(e) => {
            let kind = match e {
                dualpose_data::DataError::Missing { .. } => ProblemKind::MissingFile,
                _ => ProblemKind::Unreadable,
            };
            (kind, e.path().to_path_buf(), e.message())
        }
        other => (
            ProblemKind::Unreadable,
            path.to_path_buf(),
            other.to_string(),
        ),
    };
    Problem {
        kind,
        frame: frame.to_string(),
        path,
        message,
    }
}

fn test_root(test: &TestSection) -> &Path {
    match test {
        TestSection::Nocs(s) => &s.root,
        TestSection::Ycb(s) => &s.root,
        TestSection::Linemod(s) => &s.root,
    }
}

/// The check of the test split: the detection pickles (NOCS), the keyframes with PoseCNN's
/// results when configured (YCB-Video), or the test frames with SegNet's masks when configured
/// (LineMOD).
fn test_check(test: &TestSection) -> Result<SplitCheck> {
    let (frames, layout) = match test {
        TestSection::Nocs(s) => {
            let dir = s.root.join(&s.detections);
            let files = dualpose_eval::results::result_files(&dir)?;
            let frames = files.iter().map(|f| f.display().to_string()).collect();
            (frames, Layout::NocsDetections)
        }
        TestSection::Ycb(s) => {
            let frames = dualpose_data::nocs::read_image_list(&s.root.join(&s.list))?;
            let posecnn = (!s.posecnn.as_os_str().is_empty()).then(|| s.posecnn.clone());
            let layout = Layout::Ycb {
                classes: s.classes.clone(),
                models: s.models.clone(),
                posecnn,
            };
            (frames, layout)
        }
        TestSection::Linemod(s) => {
            let frames = linemod_frames(&s.root, &s.objects, s.list)?;
            (frames, Layout::Linemod { segnet: s.segnet })
        }
    };
    Ok(SplitCheck {
        name: "test".into(),
        root: test_root(test).to_path_buf(),
        frames,
        layout,
    })
}
