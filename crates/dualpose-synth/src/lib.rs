//! Synthetic datasets in the exact NOCS CAMERA / REAL file formats, so that training and
//! evaluation run without downloads.
//!
//! - [`shapes`]: procedural meshes of the six NOCS categories and distractors ([`mesh`]).
//! - [`scene`]: objects resting on a table and camera views of them.
//! - [`render`]: a CPU z-buffer renderer giving colour, exact depth, instance ids and NOCS maps.
//! - [`dataset`]: the whole dataset on disk (frames, model files, SPD labels, segmentation
//!   results, image lists, manifest), generated in parallel and deterministic from a seed.
//! - [`preview`]: a contact sheet of one frame's maps.

pub mod dataset;
pub mod mesh;
pub mod preview;
pub mod render;
pub mod scene;
pub mod shapes;

use std::path::PathBuf;

pub use dataset::{SynthConfig, SynthSummary, generate};

/// Errors of the generator.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Reading or writing a dataset file failed.
    #[error(transparent)]
    Data(#[from] dualpose_data::DataError),
    /// The output folder already holds files (nothing is overwritten).
    #[error("{}: the output folder is not empty; choose a new folder (nothing was written)", path.display())]
    OutputNotEmpty {
        /// The folder.
        path: PathBuf,
    },
    /// A setting is out of range.
    #[error("invalid setting: {0}")]
    Config(String),
    /// A pickle could not be encoded.
    #[error("{}: {message}", path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}
