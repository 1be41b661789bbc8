//! Pickles from Python: any numpy pickle numpy-exact, the NOCS result files (validated by the
//! evaluator's reader) and detection files (validated by the data reader), and generated
//! REAL275-like result frames.

use std::path::{Path, PathBuf};

use dualpose_eval::results::{
    FrameResult, read_results_file, write_results_file, write_results_list,
};
use dualpose_pickle::Value;
use pyo3::prelude::*;
use pyo3::types::PyList;

use crate::{convert, errors};

pub fn register(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_function(wrap_pyfunction!(read_pickle, module)?)?;
    module.add_function(wrap_pyfunction!(write_pickle, module)?)?;
    module.add_function(wrap_pyfunction!(read_results, module)?)?;
    module.add_function(wrap_pyfunction!(write_results, module)?)?;
    module.add_function(wrap_pyfunction!(read_detections, module)?)?;
    module.add_function(wrap_pyfunction!(write_detections, module)?)?;
    module.add_function(wrap_pyfunction!(generated_results, module)?)?;
    Ok(())
}

fn read_value(py: Python<'_>, path: &Path) -> PyResult<Value> {
    py.detach(|| {
        let bytes = std::fs::read(path).map_err(|e| errors::io(path, &e))?;
        dualpose_pickle::from_bytes(&bytes)
            .map_err(|e| errors::value(format!("{}: {e}", path.display())))
    })
}

fn write_value(py: Python<'_>, path: &Path, value: &Value, protocol: u8) -> PyResult<()> {
    let bytes = dualpose_pickle::to_bytes(value, protocol)
        .map_err(|e| errors::value(format!("{}: {e}", path.display())))?;
    py.detach(|| dualpose_io::write_atomically(path, &bytes))
        .map_err(|e| errors::io(path, &e))
}

/// Reads any pickle of numpy's subset, as `pickle.load` would.
#[pyfunction]
fn read_pickle(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyAny>> {
    let value = read_value(py, &path)?;
    convert::to_python(py, &value)
}

/// Writes `object` as a pickle of `protocol`, atomically.
#[pyfunction]
#[pyo3(signature = (path, object, protocol))]
fn write_pickle(path: PathBuf, object: &Bound<'_, PyAny>, protocol: u8) -> PyResult<()> {
    let value = convert::from_python(object, "object")?;
    write_value(object.py(), &path, &value, protocol)
}

fn frames_to_python<'py>(py: Python<'py>, frames: &[FrameResult]) -> PyResult<Bound<'py, PyList>> {
    let items = frames
        .iter()
        .map(|f| convert::to_python(py, &f.to_value()))
        .collect::<PyResult<Vec<_>>>()?;
    PyList::new(py, items)
}

/// Reads a NOCS results pickle (one dict or a list): its frames in the evaluator's form.
#[pyfunction]
fn read_results(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyList>> {
    let frames = py
        .detach(|| read_results_file(&path))
        .map_err(errors::eval)?;
    frames_to_python(py, &frames)
}

/// Writes result frames (dicts with a results pickle's keys) to one pickle, after checking them
/// as the evaluator reads them; one frame is written as a dict, several as a list.
#[pyfunction]
fn write_results(path: PathBuf, frames: &Bound<'_, PyList>) -> PyResult<()> {
    let frames = convert::result_frames(frames)?;
    let written = match frames.as_slice() {
        [] => {
            return Err(errors::value(format!(
                "{}: no frames to write",
                path.display()
            )));
        }
        [one] => write_results_file(&path, one),
        many => write_results_list(&path, many),
    };
    written.map_err(errors::eval)
}

/// Reads a detection pickle (DualPoseNet's segmentation results or SPD's Mask R-CNN results),
/// checked, as its dict.
#[pyfunction]
fn read_detections(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyAny>> {
    let detections = py
        .detach(|| dualpose_data::nocs::read_detections(&path))
        .map_err(errors::data)?;
    convert::to_python(py, &detections.dict)
}

/// Writes a detection dict after checking it as the data reader reads it.
#[pyfunction]
#[pyo3(signature = (path, detections, protocol))]
fn write_detections(path: PathBuf, detections: &Bound<'_, PyAny>, protocol: u8) -> PyResult<()> {
    let value = convert::from_python(detections, "detections")?;
    let checked = dualpose_data::nocs::parse_detections(value)
        .map_err(|m| errors::value(format!("detections: {m}")))?;
    write_value(detections.py(), &path, &checked.dict, protocol)
}

/// `images` generated REAL275-like result frames (2 to 6 objects, noisy predictions, misses,
/// confusions), the same for the same `seed`.
#[pyfunction]
fn generated_results(py: Python<'_>, images: usize, seed: u64) -> PyResult<Bound<'_, PyList>> {
    let frames = py.detach(|| dualpose_eval::generated::generated_frames(images, seed));
    frames_to_python(py, &frames)
}
