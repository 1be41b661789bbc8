//! The crate's error type: every failure names the file, key or value it is about, with the
//! context of what was being done.

use std::path::PathBuf;

use dualpose_data::DataError;
use dualpose_model::ModelError;

/// Errors of training, evaluation and inference.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A dataset or cache file could not be read or written.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The network could not be built or run.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Metrics or result files.
    #[error(transparent)]
    Eval(#[from] dualpose_eval::EvalError),
    /// Dataset generation.
    #[cfg(feature = "synth")]
    #[error(transparent)]
    Synth(#[from] dualpose_synth::SynthError),
    /// A network could not be exported to ONNX.
    #[error(transparent)]
    Onnx(#[from] dualpose_onnx::OnnxError),
    /// A plot could not be drawn or written.
    #[error(transparent)]
    Plot(#[from] dualpose_plot::PlotError),
    /// An I/O error (the context names the file).
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// JSON encoding or decoding.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// A configuration key or value is unknown or invalid.
    #[error("{message}")]
    Config {
        /// The key (`data.batch_size`, `model.kind`, a section as `vinet.ts`; `--set` for a
        /// malformed assignment; empty for the file as a whole).
        key: String,
        /// What is wrong, naming the key.
        message: String,
    },
    /// Another process is training in the run folder.
    #[error("{message}")]
    RunFolderInUse {
        /// The run folder.
        dir: PathBuf,
        /// The process holding it, when its lock file names one.
        pid: Option<u32>,
        /// What happened, naming both.
        message: String,
    },
    /// A stage folder already holds checkpoints and the run was not asked to resume.
    #[error("{message}")]
    WouldOverwrite {
        /// The stage folder.
        dir: PathBuf,
        /// What happened and what to pass.
        message: String,
    },
    /// A loss or a parameter became NaN or infinite.
    #[error("{message}")]
    NonFinite {
        /// The step it happened at.
        step: usize,
        /// The last good checkpoint, to resume from; `None` before the first.
        last_good: Option<PathBuf>,
        /// What happened, naming the step, the batch and the last good checkpoint.
        message: String,
    },
    /// A checkpoint file does not match the checksum its `state.json` records.
    #[error("{message}")]
    Corrupted {
        /// The file.
        path: PathBuf,
        /// What differs.
        message: String,
    },
    /// A file or folder the request needs is not there (a checkpoint, a run's second stage,
    /// the detections of a split).
    #[error("{message}")]
    NotFound {
        /// What is missing.
        path: PathBuf,
        /// The message.
        message: String,
    },
    /// A checkpoint or cache that exists but does not fit the request (another network, another
    /// first stage, another grid).
    #[error("{message}")]
    Incompatible {
        /// The checkpoint or cache.
        path: PathBuf,
        /// The message.
        message: String,
    },
    /// An invalid argument or state, described in full.
    #[error("{0}")]
    Invalid(String),
    /// Another error with what was being done when it happened.
    #[error("{context}: {source}")]
    Context {
        /// What was being done.
        context: String,
        /// The underlying error.
        source: Box<TrainError>,
    },
}

/// `Result` with [`TrainError`].
pub type Result<T, E = TrainError> = std::result::Result<T, E>;

impl TrainError {
    /// A [`TrainError::Config`] error about `key`.
    pub fn config(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Config {
            key: key.into(),
            message: message.into(),
        }
    }

    /// An [`TrainError::Invalid`] error with `message`.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::Invalid(message.into())
    }

    /// A [`TrainError::NotFound`] error about `path`.
    pub fn not_found(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::NotFound {
            path: path.into(),
            message: message.into(),
        }
    }

    /// The error under any [`TrainError::Context`] layers: what to match on.
    pub fn root(&self) -> &TrainError {
        match self {
            Self::Context { source, .. } => source.root(),
            other => other,
        }
    }
}

/// Adds context to errors, as `anyhow::Context` does, keeping [`TrainError`] as the type (for
/// `Result`s only: a missing `Option` value names its own error kind with `ok_or_else`).
pub trait Context<T> {
    /// Wraps the error with `context`.
    fn context(self, context: impl Into<String>) -> Result<T>;
    /// Wraps the error with the context `f` builds (only on failure).
    fn with_context<S: Into<String>>(self, f: impl FnOnce() -> S) -> Result<T>;
}

impl<T, E: Into<TrainError>> Context<T> for std::result::Result<T, E> {
    fn context(self, context: impl Into<String>) -> Result<T> {
        self.map_err(|e| TrainError::Context {
            context: context.into(),
            source: Box::new(e.into()),
        })
    }

    fn with_context<S: Into<String>>(self, f: impl FnOnce() -> S) -> Result<T> {
        self.map_err(|e| TrainError::Context {
            context: f().into(),
            source: Box::new(e.into()),
        })
    }
}

/// Returns early with a [`TrainError::Invalid`] built by `format!`, with a configuration error
/// about a key (`fail!(Config["data.batch_size"]; "...", ...)`), or with the variant named before
/// a `;`.
macro_rules! fail {
    (Config[$key:expr]; $($arg:tt)*) => {
        return Err($crate::error::TrainError::config($key, format!($($arg)*)))
    };
    (NotFound[$path:expr]; $($arg:tt)*) => {
        return Err($crate::error::TrainError::not_found($path, format!($($arg)*)))
    };
    (Incompatible[$path:expr]; $($arg:tt)*) => {
        return Err($crate::error::TrainError::Incompatible {
            path: std::path::PathBuf::from($path),
            message: format!($($arg)*),
        })
    };
    ($variant:ident; $($arg:tt)*) => {
        return Err($crate::error::TrainError::$variant(format!($($arg)*)))
    };
    ($($arg:tt)*) => {
        return Err($crate::error::TrainError::Invalid(format!($($arg)*)))
    };
}
pub(crate) use fail;

/// An error as one message for a person: the error and each cause once (a cause whose text the
/// message already holds is not repeated, the libraries' messages ending with their causes),
/// and a full disk said in words.
pub fn describe_error(error: &(dyn std::error::Error + 'static)) -> String {
    let mut message = error.to_string();
    let mut causes = Vec::new();
    let mut cause = error.source();
    while let Some(c) = cause {
        causes.push(c);
        cause = c.source();
    }
    for cause in &causes {
        let text = cause.to_string();
        if !message.contains(&text) {
            message.push_str(": ");
            message.push_str(&text);
        }
    }
    // Burn's store errors carry the I/O error as text only.
    let disk_full = message.contains("No space left on device")
        || std::iter::once(error).chain(causes).any(|cause| {
            cause
                .downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::StorageFull)
        });
    if disk_full {
        message.push_str("\n(the disk is full: free space there, or write elsewhere)");
    }
    message
}
