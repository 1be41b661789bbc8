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

/// The dataset catalogue ([`dualpose_geometry::datasets::Dataset`]) as JSON values: for each
/// family its title, level, labels (`[label, name]` pairs), symmetric labels and cameras.
fn dataset_catalogue() -> serde_json::Value {
    use dualpose_geometry::datasets::{Dataset, Level};
    let entry = |d: Dataset| {
        let labels = d.labels();
        let symmetric: Vec<u8> = labels
            .iter()
            .map(|&(label, _)| label)
            .filter(|&label| d.is_symmetric(u32::from(label)))
            .collect();
        let cameras: serde_json::Map<String, serde_json::Value> = d
            .cameras()
            .iter()
            .map(|c| {
                let k = c.intrinsics;
                (
                    c.name.to_string(),
                    serde_json::json!([k.fx, k.fy, k.cx, k.cy]),
                )
            })
            .collect();
        let level = match d.level() {
            Level::Category => "category",
            Level::Instance => "instance",
        };
        serde_json::json!({
            "title": d.title(),
            "level": level,
            "labels": labels,
            "symmetric": symmetric,
            "cameras": cameras,
        })
    };
    Dataset::ALL
        .into_iter()
        .map(|d| (d.name().to_string(), entry(d)))
        .collect::<serde_json::Map<_, _>>()
        .into()
}

/// The native module behind the `dualpose` package.
#[pymodule(name = "_native")]
fn native(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add("__version__", env!("CARGO_PKG_VERSION"))?;
    module.add(
        "CLASS_NAMES",
        dualpose_geometry::datasets::nocs::CLASS_NAMES.to_vec(),
    )?;
    module.add("DATASETS_JSON", dataset_catalogue().to_string())?;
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
