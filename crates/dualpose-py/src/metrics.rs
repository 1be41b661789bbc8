//! The evaluators from Python: NOCS mAP and DualPoseNet's combined metric from a folder of
//! result pickles or from in-memory frames (the same `FrameResult` reader, so the two agree
//! by construction), and the instance-level distances and accuracies on arrays.

use std::path::PathBuf;

use dualpose_eval::instance::{self, RigidPose};
use dualpose_eval::nocs::{ClassAps, EvalOptions, NocsMetrics};
use dualpose_eval::report::{Report, score_frames, score_results_dir};
use dualpose_geometry::iou::IouMode;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::{convert, errors};

pub fn register(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_function(wrap_pyfunction!(score_folder, module)?)?;
    module.add_function(wrap_pyfunction!(score_frame_list, module)?)?;
    module.add_function(wrap_pyfunction!(pose_distances, module)?)?;
    module.add_function(wrap_pyfunction!(adds_auc, module)?)?;
    module.add_function(wrap_pyfunction!(accuracy_below, module)?)?;
    module.add_function(wrap_pyfunction!(linemod_accuracy, module)?)?;
    Ok(())
}

fn options(iou: &str) -> PyResult<EvalOptions> {
    let iou_mode: IouMode = iou
        .parse()
        .map_err(|e| errors::value(format!("iou: {e}")))?;
    Ok(EvalOptions {
        iou_mode,
        ..EvalOptions::default()
    })
}

/// Scores every `*.pkl` under `folder`: `(report JSON, AP arrays, skipped files)`; writes the
/// JSON report and the curves PNG where asked.
#[pyfunction]
#[pyo3(signature = (folder, iou, skip_bad, json, curves))]
fn score_folder<'py>(
    py: Python<'py>,
    folder: PathBuf,
    iou: &str,
    skip_bad: bool,
    json: Option<PathBuf>,
    curves: Option<PathBuf>,
) -> PyResult<(String, Bound<'py, PyDict>, Vec<String>)> {
    let options = options(iou)?;
    let scored = py
        .detach(|| {
            let scored = score_results_dir(&folder, options, skip_bad)?;
            scored.write(json.as_deref(), curves.as_deref())?;
            Ok::<_, dualpose_eval::EvalError>(scored)
        })
        .map_err(errors::eval)?;
    let skipped = scored.bad.iter().map(ToString::to_string).collect();
    Ok((
        scored.report.to_json(),
        ap_arrays(py, &scored.metrics)?,
        skipped,
    ))
}

/// Scores in-memory frames (dicts with the keys of a results pickle): `(report JSON, AP arrays)`.
#[pyfunction]
#[pyo3(signature = (frames, iou))]
fn score_frame_list<'py>(
    py: Python<'py>,
    frames: &Bound<'py, PyList>,
    iou: &str,
) -> PyResult<(String, Bound<'py, PyDict>)> {
    let options = options(iou)?;
    let frames = convert::result_frames(frames)?;
    if frames.is_empty() {
        return Err(errors::value("frames: no frames to score"));
    }
    let (metrics, report): (NocsMetrics, Report) = py.detach(|| score_frames(&frames, options));
    Ok((report.to_json(), ap_arrays(py, &metrics)?))
}

/// The average precisions as arrays (percent, NaN where undefined), one row per class and a
/// last row for their mean, with the threshold grids.
fn ap_arrays<'py>(py: Python<'py>, metrics: &NocsMetrics) -> PyResult<Bound<'py, PyDict>> {
    let t = &metrics.options.thresholds;
    let rows: Vec<(&str, &ClassAps)> = metrics
        .per_class
        .iter()
        .map(|(id, aps)| {
            (
                dualpose_geometry::datasets::nocs::class_name(*id).unwrap_or("?"),
                aps,
            )
        })
        .chain(std::iter::once(("mean", &metrics.mean)))
        .collect();
    let percent = |values: Vec<f64>| values.into_iter().map(|v| 100.0 * v).collect::<Vec<_>>();
    let n = rows.len();
    let iou: Vec<f64> = rows.iter().flat_map(|(_, a)| &a.iou).copied().collect();
    let pose: Vec<f64> = rows
        .iter()
        .flat_map(|(_, a)| a.pose.iter().flatten())
        .copied()
        .collect();
    let combined: Vec<f64> = rows
        .iter()
        .flat_map(|(_, a)| a.combined.iter().flatten().flatten())
        .copied()
        .collect();
    let dict = PyDict::new(py);
    dict.set_item(
        "classes",
        rows.iter().map(|(name, _)| *name).collect::<Vec<_>>(),
    )?;
    for (key, grid) in [
        ("iou_thresholds", &t.iou),
        ("degrees", &t.degrees),
        ("shifts_cm", &t.shifts_cm),
        ("combined_iou", &t.combined_iou),
        ("combined_degrees", &t.combined_degrees),
        ("combined_shifts", &t.combined_shifts),
    ] {
        dict.set_item(key, PyArray1::from_slice(py, grid))?;
    }
    let (nd, ns) = (t.degrees.len(), t.shifts_cm.len());
    let (ci, cd, cs) = (
        t.combined_iou.len(),
        t.combined_degrees.len(),
        t.combined_shifts.len(),
    );
    dict.set_item(
        "iou",
        PyArray1::from_vec(py, percent(iou)).reshape([n, t.iou.len()])?,
    )?;
    dict.set_item(
        "pose",
        PyArray1::from_vec(py, percent(pose)).reshape([n, nd, ns])?,
    )?;
    dict.set_item(
        "combined",
        PyArray1::from_vec(py, percent(combined)).reshape([n, ci, cd, cs])?,
    )?;
    let counts =
        |f: fn(&ClassAps) -> usize| rows.iter().map(|(_, a)| f(a) as i64).collect::<Vec<_>>();
    dict.set_item("num_gt", PyArray1::from_vec(py, counts(|a| a.num_gt)))?;
    dict.set_item("num_pred", PyArray1::from_vec(py, counts(|a| a.num_pred)))?;
    Ok(dict)
}

fn rigid_poses(poses: &PyReadonlyArray3<'_, f64>, name: &str) -> PyResult<Vec<RigidPose>> {
    let shape = poses.shape();
    if !(3..=4).contains(&shape[1]) || shape[2] != 4 {
        return Err(errors::value(format!(
            "{name}: shape {shape:?}, expected (n, 4, 4) or (n, 3, 4) rigid poses"
        )));
    }
    let view = poses.as_array();
    Ok((0..shape[0])
        .map(|k| RigidPose {
            rotation: Matrix3::from_fn(|r, c| view[[k, r, c]]),
            translation: Vector3::from_fn(|r, _| view[[k, r, 3]]),
        })
        .collect())
}

/// ADD (or ADD-S with `symmetric`) of `model` (n, 3) between each ground-truth pose and its
/// estimate ((k, 4, 4) each): k distances in the model's unit.
#[pyfunction]
#[pyo3(signature = (model, gt, estimate, symmetric))]
fn pose_distances(
    py: Python<'_>,
    model: PyReadonlyArray2<'_, f64>,
    gt: PyReadonlyArray3<'_, f64>,
    estimate: PyReadonlyArray3<'_, f64>,
    symmetric: bool,
) -> PyResult<Vec<f64>> {
    if model.shape()[1] != 3 || model.shape()[0] == 0 {
        return Err(errors::value(format!(
            "model: shape {:?}, expected (n, 3) points with n > 0",
            model.shape()
        )));
    }
    let view = model.as_array();
    let points: Vec<Vector3<f64>> = (0..view.nrows())
        .map(|i| Vector3::new(view[[i, 0]], view[[i, 1]], view[[i, 2]]))
        .collect();
    let gt = rigid_poses(&gt, "gt")?;
    let estimate = rigid_poses(&estimate, "estimate")?;
    if gt.len() != estimate.len() {
        return Err(errors::value(format!(
            "gt has {} poses but estimate has {}",
            gt.len(),
            estimate.len()
        )));
    }
    Ok(py.detach(|| {
        gt.iter()
            .zip(&estimate)
            .map(|(g, e)| {
                if symmetric {
                    instance::add_s(&points, g, e)
                } else {
                    instance::add(&points, g, e)
                }
            })
            .collect()
    }))
}

/// The YCB-Video toolbox's AUC of the accuracy-threshold curve up to `max_distance`, in [0, 1].
#[pyfunction]
fn adds_auc(distances: Vec<f64>, max_distance: f64) -> PyResult<f64> {
    if !(max_distance.is_finite() && max_distance > 0.0) {
        return Err(errors::value(format!(
            "max_distance: {max_distance} is not a positive distance"
        )));
    }
    Ok(instance::adds_auc(&distances, max_distance))
}

/// The fraction of distances strictly below `threshold`.
#[pyfunction]
fn accuracy_below(distances: Vec<f64>, threshold: f64) -> f64 {
    instance::accuracy_below(&distances, threshold)
}

/// LineMOD's accuracy: the fraction of distances strictly below 10 % of their diameter.
#[pyfunction]
fn linemod_accuracy(distances: Vec<f64>, diameters: Vec<f64>) -> PyResult<f64> {
    if distances.len() != diameters.len() {
        return Err(errors::value(format!(
            "{} distances but {} diameters",
            distances.len(),
            diameters.len()
        )));
    }
    if distances.is_empty() {
        return Ok(0.0);
    }
    let passed = distances
        .iter()
        .zip(&diameters)
        .filter(|&(&d, &diameter)| instance::linemod_passes(d, diameter))
        .count();
    Ok(passed as f64 / distances.len() as f64)
}
