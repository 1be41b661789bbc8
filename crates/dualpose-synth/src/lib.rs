//! Synthetic datasets in the exact NOCS CAMERA / REAL file formats, so that training and
//! evaluation run without downloads.
//!
//! - [`shapes`]: procedural meshes of the six NOCS categories and distractors ([`mesh`]).
//! - [`scene`]: objects resting on a table and camera views of them.
//! - [`render`]: a CPU z-buffer renderer giving colour, exact depth, instance ids and NOCS maps.
//! - [`SynthConfig`]: the generator's settings of a NOCS-format dataset, from [`SynthSettings`].
//! - [`dataset`]: the whole dataset on disk (frames, model files, SPD labels, segmentation
//!   results, image lists, manifest), generated in parallel and deterministic from a seed.
//!   What a frame shows for its label and segmentation pickles is `segmentation`'s.
//! - [`preview`]: a contact sheet of one frame's maps.
//! - [`instance_level`]: YCB-Video and LineMOD layouts of fixed object instances in cluttered
//!   scenes (the instance-level path).

mod config;
pub mod dataset;
mod frame_maps;
pub mod instance_level;
pub mod mesh;
pub mod preview;
pub mod render;
pub mod scene;
mod segmentation;
pub mod shapes;
mod summary;

use std::path::PathBuf;

pub use config::SynthConfig;
pub use dataset::{SynthSummary, generate};
pub use dualpose_data::synthesize::{SynthSettings, SynthStyle};
pub use instance_level::{InstanceSummary, generate_instance_level};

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

/// What [`generate_style`] wrote.
#[derive(Debug, Clone)]
pub enum Generated {
    /// A NOCS-style dataset.
    Nocs(SynthSummary),
    /// An instance-level dataset.
    Instance(InstanceSummary),
}

impl Generated {
    /// Frames over all splits.
    pub fn images(&self) -> usize {
        match self {
            Self::Nocs(s) => s.images.iter().sum(),
            Self::Instance(s) => s.frames.iter().sum(),
        }
    }

    /// Wall-clock seconds.
    pub fn seconds(&self) -> f64 {
        match self {
            Self::Nocs(s) => s.seconds,
            Self::Instance(s) => s.seconds,
        }
    }
}

/// Generates a dataset of any style into `out` (`config.style` is replaced by the NOCS style of
/// `style`).
pub fn generate_style(
    style: SynthStyle,
    config: &SynthConfig,
    out: &std::path::Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Generated, SynthError> {
    match style {
        SynthStyle::Nocs(nocs) => {
            if config.colours_seed.is_some() {
                return Err(SynthError::Config(format!(
                    "style {style}: colours_seed recolours the fixed objects of the instance-level styles (ycb, linemod); NOCS-style colours are drawn per scene"
                )));
            }
            let config = SynthConfig {
                style: nocs,
                ..config.clone()
            };
            generate(&config, out, progress).map(Generated::Nocs)
        }
        SynthStyle::Instance(instance) => {
            generate_instance_level(instance, config, out, progress).map(Generated::Instance)
        }
    }
}
