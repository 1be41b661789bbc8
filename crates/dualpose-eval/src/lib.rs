//! Evaluation for category- and instance-level pose estimation, with no Burn dependency.
//!
//! - [`classes`]: the evaluated NOCS categories and which of them the evaluators treat as symmetric.
//! - [`generated`]: REAL275-like result frames for benchmarks and tests.
//! - [`pose_error`]: symmetry-aware rotation error and translation error.
//! - [`ap`]: VOC all-point average precision over score-ranked matches.
//! - [`matching`]: the per-image, per-class greedy matchers (IoU, pose, combined).
//! - [`nocs`]: NOCS-style mAP over the full threshold grids and DualPoseNet's combined metric.
//! - [`results`]: the "final results" pickles every NOCS-family method writes.
//! - [`report`]: the report of `dualpose metrics` (table, JSON, curves).
//! - [`instance`]: ADD, ADD-S (k-d tree), the YCB-Video AUC and LineMOD's ADD(S) accuracy.
//! - [`instance_report`]: the instance-level evaluator (distances per object, report, summary).
//!
//! The semantics follow the reference evaluators exactly (strict `>` on IoU, the IoU-0.1
//! pre-filter for pose matching, `<=` on pose thresholds, NaN behaviour); the one rule they leave
//! to the sort implementation, the order of tied scores, is fixed here: a stable ascending sort
//! then a reversal, so tied predictions come out in descending index order (what NumPy's
//! `argsort(...)[::-1]` gives for up to 16 elements).

pub mod ap;
pub mod classes;
pub mod generated;
pub mod instance;
pub mod instance_report;
mod kdtree;
pub mod matching;
pub mod nocs;
pub mod pose_error;
pub mod report;
pub mod results;
mod sorting;

pub use kdtree::KdTree;

/// Errors of the evaluation crate.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A result file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A result file is not a valid pickle.
    #[error("{path}: {source}")]
    Pickle {
        /// The file.
        path: String,
        /// What is wrong with the pickle.
        source: dualpose_pickle::PickleError,
    },
    /// A result file parsed but its content is not a valid results dict.
    #[error("{path}: {message}")]
    Content {
        /// The file.
        path: String,
        /// What is wrong, naming the key.
        message: String,
    },
    /// No result files were found.
    #[error("no result pickles (*.pkl) found under {0}")]
    NoResults(String),
    /// A plot could not be written.
    #[error(transparent)]
    Plot(#[from] dualpose_plot::PlotError),
}
