//! Library errors as Python exceptions: file problems become `OSError` (`FileNotFoundError`
//! for a missing file, `FileExistsError` for an output folder that is not empty or a stage
//! that would be overwritten, `dualpose.CorruptedError` for a checkpoint file that fails its
//! checksum, `BlockingIOError` for a run folder another process holds), a non-finite loss
//! `FloatingPointError`, everything else `ValueError`, each with the library's message, which
//! names the file, key or argument.

use std::io::ErrorKind;

use dualpose_data::DataError;
use dualpose_eval::EvalError;
use dualpose_synth::SynthError;
use dualpose_train::TrainError;
use pyo3::PyErr;
use pyo3::exceptions::{
    PyBlockingIOError, PyFileExistsError, PyFileNotFoundError, PyFloatingPointError, PyOSError,
    PyValueError,
};

pyo3::create_exception!(
    _native,
    CorruptedError,
    PyOSError,
    "A file does not match the checksum recorded for it (a checkpoint's `state.json`): it is corrupted."
);

/// How a failure is raised in Python.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Missing,
    Exists,
    Os,
    Value,
    Corrupted,
    InUse,
    NonFinite,
}

fn io_kind(error: &std::io::Error) -> Kind {
    if error.kind() == ErrorKind::NotFound {
        Kind::Missing
    } else {
        Kind::Os
    }
}

fn data_kind(error: &DataError) -> Kind {
    match error {
        DataError::Io { source, .. } => io_kind(source),
        DataError::Missing { .. } => Kind::Missing,
        _ => Kind::Value,
    }
}

fn eval_kind(error: &EvalError) -> Kind {
    match error {
        EvalError::Io { source, .. } => io_kind(source),
        EvalError::NoResults(_) => Kind::Missing,
        _ => Kind::Value,
    }
}

fn train_kind(error: &TrainError) -> Kind {
    match error.root() {
        TrainError::Data(e) => data_kind(e),
        TrainError::Eval(e) => eval_kind(e),
        TrainError::Io(e) => io_kind(e),
        TrainError::Synth(e) => synth_kind(e),
        TrainError::Corrupted { .. } => Kind::Corrupted,
        TrainError::NotFound { .. } => Kind::Missing,
        TrainError::WouldOverwrite { .. } => Kind::Exists,
        TrainError::RunFolderInUse { .. } => Kind::InUse,
        TrainError::NonFinite { .. } => Kind::NonFinite,
        _ => Kind::Value,
    }
}

fn synth_kind(error: &SynthError) -> Kind {
    match error {
        SynthError::Data(e) => data_kind(e),
        SynthError::OutputNotEmpty { .. } => Kind::Exists,
        _ => Kind::Value,
    }
}

fn raise(kind: Kind, message: String) -> PyErr {
    match kind {
        Kind::Missing => PyFileNotFoundError::new_err(message),
        Kind::Exists => PyFileExistsError::new_err(message),
        Kind::Os => PyOSError::new_err(message),
        Kind::Value => PyValueError::new_err(message),
        Kind::Corrupted => CorruptedError::new_err(message),
        Kind::InUse => PyBlockingIOError::new_err(message),
        Kind::NonFinite => PyFloatingPointError::new_err(message),
    }
}

/// A training-library error as a Python exception.
pub fn train(error: TrainError) -> PyErr {
    raise(train_kind(&error), error.to_string())
}

/// An evaluation-library error as a Python exception.
pub fn eval(error: EvalError) -> PyErr {
    raise(eval_kind(&error), error.to_string())
}

/// A generator error as a Python exception.
pub fn synth(error: SynthError) -> PyErr {
    raise(synth_kind(&error), error.to_string())
}

/// A data-library error as a Python exception.
pub fn data(error: DataError) -> PyErr {
    raise(data_kind(&error), error.to_string())
}

/// An I/O error about `path` as a Python exception naming it.
pub fn io(path: &std::path::Path, error: &std::io::Error) -> PyErr {
    raise(io_kind(error), format!("{}: {error}", path.display()))
}

/// A `ValueError` with `message`.
pub fn value(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}
