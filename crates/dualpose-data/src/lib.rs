//! Dataset file formats and the instance pipeline of DualPoseNet.
//!
//! - [`png_io`]: 8- and 16-bit PNG reading and atomic writing.
//! - [`nocs`]: the NOCS CAMERA / REAL per-frame files (colour, depth, mask, coordinate map, meta),
//!   object model files, SPD `_label.pkl` files and detection pickles.
//! - [`colour`]: torchvision's colour jitter (DenseFusion's and VI-Net's training augmentation).
//! - [`instance`]: masked pixels to the centred point cloud of one object and its targets.
//!
//! Every reader returns a [`DataError`] that names the file and what is wrong; none panics on
//! malformed input.

pub mod cache;
pub mod check;
pub mod colour;
pub mod densefusion;
pub mod instance;
pub mod linemod;
pub mod loader;
pub mod mat;
pub mod models;
pub mod nocs;
pub mod ply;
pub mod png_io;
pub mod prepare;
pub mod problem;
pub mod synthesize;
pub mod ycb;

use std::path::{Path, PathBuf};

/// Errors of the dataset readers and writers.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A file exists but its content is not what the format requires.
    #[error("{}: {message}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A required file is missing.
    #[error("{}: missing file", path.display())]
    Missing {
        /// The file.
        path: PathBuf,
    },
    /// With `data.on_error = "skip"`, more frames could not be read than `data.max_skipped`
    /// allows.
    #[error(
        "{}: {count} frames could not be read, more than data.max_skipped allows ({limit}); the first of each kind:\n{first}",
        path.display()
    )]
    TooManyUnreadable {
        /// The split's root.
        path: PathBuf,
        /// Frames that could not be read so far.
        count: usize,
        /// The limit, as configured and in frames.
        limit: String,
        /// The first few of each kind, one per line.
        first: String,
    },
}

impl DataError {
    /// A format error for `path`.
    pub fn format(path: &Path, message: impl Into<String>) -> Self {
        Self::Format {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }

    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. }
            | Self::Format { path, .. }
            | Self::Missing { path }
            | Self::TooManyUnreadable { path, .. } => path,
        }
    }

    /// What is wrong, without the file name.
    pub fn message(&self) -> String {
        match self {
            Self::Io { source, .. } => source.to_string(),
            Self::Format { message, .. } => message.clone(),
            Self::Missing { .. } => "missing file".to_string(),
            Self::TooManyUnreadable { count, limit, .. } => {
                format!("{count} frames could not be read, more than {limit}")
            }
        }
    }

    /// An I/O error for `path` (a missing file becomes [`DataError::Missing`]).
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound {
            Self::Missing {
                path: path.to_path_buf(),
            }
        } else {
            Self::Io {
                path: path.to_path_buf(),
                source,
            }
        }
    }
}

/// Writes `bytes` to `path` atomically ([`dualpose_io::write_atomically`]), naming the file in
/// the error.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    dualpose_io::write_atomically(path, bytes).map_err(|e| DataError::io(path, e))
}

/// `prefix` with `suffix` appended to its last component (`data/0048/000001` + `-color.png`),
/// as the datasets name a frame's files.
pub fn with_suffix(prefix: &Path, suffix: &str) -> PathBuf {
    let mut name = prefix.as_os_str().to_os_string();
    name.push(suffix);
    PathBuf::from(name)
}

/// Reads a whole file, naming it in the error.
pub fn read_file(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|e| DataError::io(path, e))
}

/// Reads a UTF-8 text file, naming it in the error.
pub fn read_text(path: &Path) -> Result<String, DataError> {
    let bytes = read_file(path)?;
    String::from_utf8(bytes).map_err(|_| DataError::format(path, "not UTF-8 text"))
}
