//! Deployment: what a runtime outside Burn needs around an exported graph (the observed points
//! of one masked object and their spherical maps, computed as `dualpose infer` computes them),
//! and the ONNX export itself.

use std::path::PathBuf;

use dualpose_data::instance::masked_pixels;
use dualpose_train::export::{OnnxSample, OnnxSource, export_onnx as export};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors;
use crate::predictor::Arrays;

/// Registers the functions.
pub fn register(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_function(wrap_pyfunction!(observed_points, module)?)?;
    module.add_function(wrap_pyfunction!(spherical_maps, module)?)?;
    module.add_function(wrap_pyfunction!(export_onnx, module)?)?;
    module.add_function(wrap_pyfunction!(ts_inputs, module)?)?;
    Ok(())
}

fn rows<'py>(py: Python<'py>, values: Vec<[f32; 3]>) -> PyResult<Bound<'py, PyAny>> {
    let n = values.len();
    let flat: Vec<f32> = values.into_iter().flatten().collect();
    Ok(PyArray1::from_vec(py, flat).reshape([n, 3])?.into_any())
}

fn points_of(array: &PyReadonlyArray2<'_, f32>, name: &str) -> PyResult<Vec<[f32; 3]>> {
    let values = array
        .as_slice()
        .map_err(|_| errors::value(format!("{name}: expected a C-contiguous array")))?;
    Ok(values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// The pixels of mask value `instance_id` with depth, as the network sees them: points in the
/// flipped camera frame (metres) and colours normalised as `(rgb - mean) / 255`, `[N, 3]` each.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn observed_points<'py>(
    py: Python<'py>,
    color: PyReadonlyArray3<'py, u8>,
    depth: PyReadonlyArray2<'py, f64>,
    mask: PyReadonlyArray2<'py, u8>,
    intrinsics: (f64, f64, f64, f64),
    instance_id: u8,
    depth_scale: f64,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let frame = Arrays::read(&color, &depth, &mask, intrinsics, depth_scale)?;
    let sizes = [
        (frame.color.width, frame.color.height),
        (frame.depth.width, frame.depth.height),
        (frame.mask.width, frame.mask.height),
    ];
    if sizes[1..].iter().any(|s| *s != sizes[0]) {
        return Err(errors::value(format!(
            "color, depth and mask differ in size (width, height): {sizes:?}"
        )));
    }
    let pixels = masked_pixels(
        &frame.color,
        &frame.depth,
        |i| frame.mask.ids.get(i) == Some(&instance_id),
        None,
        &frame.intrinsics,
    );
    let (points, colours) = pixels.network_points();
    Ok((rows(py, points)?, rows(py, colours)?))
}

/// The maps of one pass: the points centred by their mean and binned with their colours on
/// the `grid`: (`dis [grid, grid, 1]`, `rgb [grid, grid, 3]`, the centroid).
#[pyfunction]
fn spherical_maps<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'py, f32>,
    colours: PyReadonlyArray2<'py, f32>,
    grid: usize,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, [f64; 3])> {
    let points = points_of(&points, "points")?;
    let colours = points_of(&colours, "colours")?;
    let (maps, centroid, _) = dualpose_model::infer::centred_maps(&points, &colours, grid);
    let n = maps.n;
    Ok((
        PyArray1::from_vec(py, maps.distance)
            .reshape([n, n, 1])?
            .into_any(),
        PyArray1::from_vec(py, maps.colour)
            .reshape([n, n, 3])?
            .into_any(),
        centroid,
    ))
}

/// `dualpose export --format onnx`: the metadata written into the model.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn export_onnx(
    py: Python<'_>,
    out: PathBuf,
    checkpoint: Option<PathBuf>,
    untrained: Option<(String, String)>,
    seed: u64,
    sample: Option<PathBuf>,
    sample_batch: usize,
    backend: &str,
) -> PyResult<Vec<(String, String)>> {
    let (_, device) = crate::predictor::backend_device(backend)?;
    let source = match (&checkpoint, &untrained) {
        (Some(path), None) => OnnxSource::Checkpoint(path),
        (None, Some((kind, preset))) => OnnxSource::Untrained { kind, preset, seed },
        _ => {
            return Err(errors::value(
                "give one of checkpoint and untrained (a (kind, preset) pair)",
            ));
        }
    };
    let sample = sample.as_deref().map(|path| OnnxSample {
        path,
        batch: sample_batch,
        seed,
    });
    let summary = py
        .detach(|| export(source, &out, sample, &device))
        .map_err(errors::train)?;
    Ok(summary.metadata)
}

/// The inputs of VI-Net's translation-and-size graph (`export --format onnx` of a run's `ts`
/// checkpoint) for instances `points [B, N, 3]` (centred, flipped frame, metres) with
/// `colours [B, N, 3]` (`rgb / 255`) of 0-based `classes`: a dict of arrays by input name,
/// the neighbourhoods computed as the library computes them.
#[pyfunction]
fn ts_inputs<'py>(
    py: Python<'py>,
    checkpoint: PathBuf,
    points: PyReadonlyArray3<'py, f32>,
    colours: PyReadonlyArray3<'py, f32>,
    classes: Vec<usize>,
    backend: &str,
) -> PyResult<Bound<'py, PyDict>> {
    use dualpose_train::export::{GraphValues, ts_graph_inputs};
    let (_, device) = crate::predictor::backend_device(backend)?;
    let dir = dualpose_train::checkpoint::resolve(&checkpoint).map_err(errors::train)?;
    let kind = dualpose_train::checkpoint::model_kind(&dir).map_err(errors::train)?;
    if kind != "vinet-ts" {
        return Err(errors::value(format!(
            "{}: a {kind} checkpoint, not VI-Net's translation-and-size network (the run's ts folder)",
            dir.display()
        )));
    }
    let state: dualpose_train::TsState =
        dualpose_train::checkpoint::read_state_as(&dir).map_err(errors::train)?;
    let instances =
        |array: &PyReadonlyArray3<'py, f32>, name: &str| -> PyResult<Vec<Vec<[f32; 3]>>> {
            let shape = array.shape().to_vec();
            let values = array
                .as_slice()
                .map_err(|_| errors::value(format!("{name}: expected a C-contiguous array")))?;
            Ok(values
                .chunks_exact(shape[1] * 3)
                .map(|instance| {
                    instance
                        .chunks_exact(3)
                        .map(|c| [c[0], c[1], c[2]])
                        .collect()
                })
                .collect())
        };
    let (points, colours) = (
        instances(&points, "points")?,
        instances(&colours, "colours")?,
    );
    let inputs = py
        .detach(|| ts_graph_inputs(&state.model, &points, &colours, &classes, &device))
        .map_err(errors::train)?;
    let dict = PyDict::new(py);
    for input in inputs {
        let array = match input.values {
            GraphValues::F32(v) => PyArray1::from_vec(py, v).reshape(input.shape)?.into_any(),
            GraphValues::I64(v) => PyArray1::from_vec(py, v).reshape(input.shape)?.into_any(),
        };
        dict.set_item(input.name, array)?;
    }
    Ok(dict)
}
