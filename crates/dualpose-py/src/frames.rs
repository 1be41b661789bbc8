//! RGB-D frames between files, numpy arrays and the data library's images: the readers of
//! `dualpose infer` as functions returning arrays, and the arrays `Predictor.predict` takes
//! turned into the images the inference reads.

use std::path::PathBuf;

use dualpose_data::nocs::{DepthMap, InstanceMask, RgbImage, read_color, read_depth, read_mask};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors;

pub fn register(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_function(wrap_pyfunction!(read_color_png, module)?)?;
    module.add_function(wrap_pyfunction!(read_depth_png, module)?)?;
    module.add_function(wrap_pyfunction!(read_mask_png, module)?)?;
    module.add_function(wrap_pyfunction!(read_meta_classes, module)?)?;
    Ok(())
}

/// An 8-bit RGB or RGBA PNG as an (H, W, 3) uint8 array.
#[pyfunction]
fn read_color_png(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyAny>> {
    let image = py.detach(|| read_color(&path)).map_err(errors::data)?;
    let (h, w) = (image.height as usize, image.width as usize);
    Ok(PyArray1::from_vec(py, image.data)
        .reshape([h, w, 3])?
        .into_any())
}

/// A depth PNG (16-bit, or CAMERA's 3-channel encoding, whose no-depth value becomes 0) as an
/// (H, W) uint16 array of its units.
#[pyfunction]
fn read_depth_png(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyAny>> {
    let depth = py
        .detach(|| read_depth(&path, true))
        .map_err(errors::data)?;
    let (h, w) = (depth.height as usize, depth.width as usize);
    Ok(PyArray1::from_vec(py, depth.millimetres)
        .reshape([h, w])?
        .into_any())
}

/// An instance mask PNG as an (H, W) uint8 array of ids.
#[pyfunction]
fn read_mask_png(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyAny>> {
    let mask = py.detach(|| read_mask(&path)).map_err(errors::data)?;
    let (h, w) = (mask.height as usize, mask.width as usize);
    Ok(PyArray1::from_vec(py, mask.ids).reshape([h, w])?.into_any())
}

/// The `(instance id, class id)` pairs of a NOCS `*_meta.txt`.
#[pyfunction]
fn read_meta_classes(py: Python<'_>, path: PathBuf) -> PyResult<Vec<(u8, u8)>> {
    py.detach(|| dualpose_train::infer::classes_of_meta(&path))
        .map_err(errors::train)
}

/// The (rows, columns) of an image argument, as the library's `u32`s.
fn size(name: &str, shape: &[usize]) -> PyResult<(u32, u32)> {
    let rows = u32::try_from(shape[0]);
    let columns = u32::try_from(shape[1]);
    match (rows, columns) {
        (Ok(r), Ok(c)) if r > 0 && c > 0 => Ok((r, c)),
        _ => Err(errors::value(format!(
            "{name}: shape {shape:?} is not an image"
        ))),
    }
}

fn contiguous<T: Copy + numpy::Element>(
    name: &str,
    values: Result<&[T], numpy::AsSliceError>,
) -> PyResult<Vec<T>> {
    values
        .map(<[T]>::to_vec)
        .map_err(|_| errors::value(format!("{name}: not a C-contiguous array")))
}

/// An (H, W, 3) uint8 array as an image.
pub fn color_image(color: &PyReadonlyArray3<'_, u8>) -> PyResult<RgbImage> {
    let shape = color.shape();
    if shape[2] != 3 {
        return Err(errors::value(format!(
            "color: shape {shape:?}, expected (H, W, 3)"
        )));
    }
    let (height, width) = size("color", shape)?;
    Ok(RgbImage {
        width,
        height,
        data: contiguous("color", color.as_slice())?,
    })
}

/// An (H, W) depth array in units of `mm_per_unit` millimetres as a depth map (millimetres,
/// rounded; negative, NaN and beyond 65,535 mm become 0, no depth).
pub fn depth_map(depth: &PyReadonlyArray2<'_, f64>, mm_per_unit: f64) -> PyResult<DepthMap> {
    if !(mm_per_unit.is_finite() && mm_per_unit > 0.0) {
        return Err(errors::value(format!(
            "depth_scale: {mm_per_unit} is not a positive number of millimetres per depth unit (0.1 for YCB-Video)"
        )));
    }
    let (height, width) = size("depth", depth.shape())?;
    let values = contiguous("depth", depth.as_slice())?;
    Ok(DepthMap::from_units(width, height, &values, mm_per_unit))
}

/// An (H, W) uint8 array of instance ids as a mask.
pub fn instance_mask(mask: &PyReadonlyArray2<'_, u8>) -> PyResult<InstanceMask> {
    let (height, width) = size("mask", mask.shape())?;
    Ok(InstanceMask {
        width,
        height,
        ids: contiguous("mask", mask.as_slice())?,
    })
}
