//! Test frames that cannot be read, under `data.on_error`: with `"stop"` the evaluation stops
//! naming the file; with `"skip"` the frame is listed in `unreadable.json` and its ground-truth
//! objects, when they can still be read, are scored as misses (no estimate), so the metric keeps
//! every object it can know of; a frame whose ground truth cannot be read either is listed as
//! not scored.

use std::path::{Path, PathBuf};

use dualpose_data::check::{FramePolicy, Problem, Skips, tally};
use serde::{Deserialize, Serialize};

use crate::check::problem_of;
use crate::error::{Context, Result, TrainError};

/// One test frame that could not be read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct UnreadableFrame {
    /// What is wrong, and with which file.
    #[serde(flatten)]
    pub problem: Problem,
    /// Whether its ground-truth objects were scored as misses (else it is not in the metric).
    pub scored_as_misses: bool,
}

/// The unreadable frames of one evaluation.
pub(crate) struct Unreadable {
    skips: Skips,
    frames: Vec<UnreadableFrame>,
}

/// The file listing them in the output folder.
fn list_path(out: &Path) -> PathBuf {
    out.join("unreadable.json")
}

impl Unreadable {
    /// None yet, of a split of `total` frames under `root`.
    pub fn new(policy: FramePolicy, total: usize, root: &Path) -> Self {
        Self {
            skips: Skips::new(policy, total, root),
            frames: Vec::new(),
        }
    }

    /// The frames an earlier evaluation into `out` could not read (they are evaluated again).
    pub fn previous(out: &Path) -> Vec<String> {
        std::fs::read_to_string(list_path(out))
            .ok()
            .and_then(|text| serde_json::from_str::<Vec<UnreadableFrame>>(&text).ok())
            .map(|frames| frames.into_iter().map(|f| f.problem.frame).collect())
            .unwrap_or_default()
    }

    /// Handles the error of `frame` (read from `path`): under `stop` the error itself; under
    /// `skip` the frame is noted and `score_misses` counts its ground truth as misses (returning
    /// whether it could), unless that makes more frames than `data.max_skipped` allows.
    pub fn frame_failed(
        &mut self,
        error: TrainError,
        frame: &str,
        path: &Path,
        score_misses: impl FnOnce() -> bool,
    ) -> Result<()> {
        if !self.skips.skipping() {
            return Err(error);
        }
        let problem = problem_of(&error, frame, path);
        let scored_as_misses = score_misses();
        self.skips.leave_out(problem.clone())?;
        self.frames.push(UnreadableFrame {
            problem,
            scored_as_misses,
        });
        Ok(())
    }

    /// Writes `unreadable.json` into `out` (removing a stale one when every frame read) and
    /// returns the paragraph the summary ends with (empty when every frame read).
    pub fn finish(self, out: &Path) -> Result<String> {
        let path = list_path(out);
        if self.frames.is_empty() {
            if path.is_file() {
                std::fs::remove_file(&path)
                    .with_context(|| format!("removing the stale {}", path.display()))?;
            }
            return Ok(String::new());
        }
        let text = serde_json::to_string_pretty(&self.frames)?;
        dualpose_data::write_atomically(&path, text.as_bytes())?;
        let scored = self.frames.iter().filter(|f| f.scored_as_misses).count();
        let mut note = format!(
            "\n{} frames could not be read (data.on_error = \"skip\", all listed in {}): {scored} scored with their ground-truth objects as misses, {} not scored (their ground truth could not be read either).\n",
            self.frames.len(),
            path.display(),
            self.frames.len() - scored
        );
        for kind in tally(self.frames.into_iter().map(|f| f.problem)) {
            note.push_str(&format!("- {}: {}\n", kind.kind, kind.count));
            for problem in &kind.first {
                note.push_str(&format!("  - {problem}\n"));
            }
        }
        Ok(note)
    }
}
