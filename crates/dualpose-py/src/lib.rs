//! `dualpose._native`: the project's libraries from Python, behind the `dualpose` package
//! (`python/dualpose/`), which adds the argument checks, the array conversions and the
//! docstrings users read.
//!
//! - [`metrics`]: NOCS mAP and the combined metric from a results folder or from in-memory
//!   frames, and ADD / ADD-S / AUC / LineMOD accuracy on arrays;
//! - [`pickles`]: numpy-exact pickles, NOCS result and detection files, generated result frames;
//! - [`synth`]: the dataset generator;
//! - [`frames`]: RGB-D frame files to arrays and arrays to frames;
//! - [`predictor`]: a trained model's predictions on one frame;
//! - [`deploy`]: the ONNX export and what a runtime computes around the graph;
//! - [`convert`], [`errors`], [`progress`]: Python values, exceptions and progress.
//!
//! Every long call releases the GIL; every library error becomes the Python exception of its
//! kind (`errors`) carrying the library's message, and nothing panics across the boundary.

use pyo3::prelude::*;

mod convert;
mod deploy;
mod errors;
mod frames;
mod metrics;
mod pickles;
mod predictor;
mod progress;
mod synth;

/// The native module behind the `dualpose` package.
#[pymodule(name = "_native")]
fn native(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add("__version__", env!("CARGO_PKG_VERSION"))?;
    module.add("CLASS_NAMES", dualpose_data::nocs::CLASS_NAMES.to_vec())?;
    module.add(
        "BACKENDS",
        dualpose_train::backend::COMPILED
            .iter()
            .map(|b| b.name())
            .collect::<Vec<_>>(),
    )?;
    module.add("DEFAULT_BACKEND", dualpose_train::backend::DEFAULT)?;
    module.add(
        "CorruptedError",
        module.py().get_type::<errors::CorruptedError>(),
    )?;
    metrics::register(module)?;
    pickles::register(module)?;
    synth::register(module)?;
    frames::register(module)?;
    deploy::register(module)?;
    module.add_class::<predictor::Predictor>()?;
    Ok(())
}
