//! Deployment: what a runtime outside Burn needs around an exported graph (the observed points
//! of one masked object and their spherical maps, computed as `dualpose infer` computes them),
//! and the ONNX export itself.

use std::path::PathBuf;

use dualpose_data::instance::masked_pixels;
use dualpose_train::export::{OnnxSample, OnnxSource, export_onnx as export};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;

use crate::errors;
use crate::predictor::Arrays;

/// Registers the functions.
pub fn register(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_function(wrap_pyfunction!(observed_points, module)?)?;
    module.add_function(wrap_pyfunction!(spherical_maps, module)?)?;
    module.add_function(wrap_pyfunction!(export_onnx, module)?)?;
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
