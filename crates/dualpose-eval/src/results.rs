//! The NOCS "final results" pickles: one dict per image with GT and predicted poses.

use std::path::{Path, PathBuf};

use dualpose_geometry::nalgebra::{Matrix4, Vector3};
use dualpose_pickle::fields::{integers, numbers, required, rows};
use dualpose_pickle::{NdArray, Value};

use crate::EvalError;

/// A ground-truth object of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct GtObject {
    /// NOCS class id (1..=6 are evaluated).
    pub class_id: i64,
    /// `[[s R, t], [0, 0, 0, 1]]` in the OpenCV camera frame (metres); `None` when absent.
    pub pose: Option<Matrix4<f64>>,
    /// Unit-diagonal box extents.
    pub scales: Vector3<f64>,
    /// Whether a mug's handle is visible (forced to true for other classes by the evaluator).
    pub handle_visible: bool,
    /// `[y1, x1, y2, x2]`, zeros when unknown.
    pub bbox: [i64; 4],
}

/// A predicted object of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictedObject {
    /// Predicted NOCS class id.
    pub class_id: i64,
    /// Predicted pose, as [`GtObject::pose`]; `None` when the method produced none.
    pub pose: Option<Matrix4<f64>>,
    /// Predicted unit-diagonal extents.
    pub scales: Vector3<f64>,
    /// Detection score.
    pub score: f64,
    /// `[y1, x1, y2, x2]`, zeros when unknown.
    pub bbox: [i64; 4],
}

/// The results of one image.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameResult {
    /// `image_path` of the dict (empty when absent).
    pub image_path: String,
    /// Ground truth.
    pub gt: Vec<GtObject>,
    /// Predictions.
    pub predictions: Vec<PredictedObject>,
}

fn pose_from(values: &[f64], key: &str, index: usize) -> Result<Matrix4<f64>, String> {
    let m = Matrix4::from_row_slice(values);
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if last != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!(
            "`{key}[{index}]` has last row {last:?}; the evaluators require exactly [0, 0, 0, 1]"
        ));
    }
    Ok(m)
}

/// `(n, 4, 4)` poses: an array, or a list of 4x4 arrays and `None`s.
fn poses(value: &Value, key: &str) -> Result<Vec<Option<Matrix4<f64>>>, String> {
    match value {
        Value::List(items) | Value::Tuple(items) => items
            .iter()
            .enumerate()
            .map(|(i, item)| match item {
                Value::None => Ok(None),
                other => {
                    let (v, _) = numbers(other, key)?;
                    if v.len() != 16 {
                        return Err(format!(
                            "`{key}[{i}]` has {} values, expected a 4x4 matrix",
                            v.len()
                        ));
                    }
                    pose_from(&v, key, i).map(Some)
                }
            })
            .collect(),
        _ => {
            let (v, shape) = numbers(value, key)?;
            if v.is_empty() {
                return Ok(Vec::new());
            }
            if shape.len() != 3 || shape[1] != 4 || shape[2] != 4 {
                return Err(format!("`{key}` has shape {shape:?}, expected (n, 4, 4)"));
            }
            v.chunks(16)
                .enumerate()
                .map(|(i, c)| pose_from(c, key, i).map(Some))
                .collect()
        }
    }
}

fn check_len(key: &str, got: usize, expected: usize, reference: &str) -> Result<(), String> {
    if got == expected {
        Ok(())
    } else {
        Err(format!(
            "`{key}` has {got} entries but `{reference}` has {expected}"
        ))
    }
}

fn bboxes(dict: &Value, key: &str, n: usize, reference: &str) -> Result<Vec<[i64; 4]>, String> {
    match dict.get(key) {
        None | Some(Value::None) => Ok(vec![[0; 4]; n]),
        Some(v) => {
            let r = rows(v, key, 4)?;
            check_len(key, r.len(), n, reference)?;
            Ok(r.iter()
                .map(|b| [b[0] as i64, b[1] as i64, b[2] as i64, b[3] as i64])
                .collect())
        }
    }
}

impl FrameResult {
    /// The image path and the ground truth of a results dict (also of DualPoseNet's
    /// segmentation-results pickles, which carry the same `gt_*` keys before predictions exist).
    pub fn ground_truth(dict: &Value) -> Result<(String, Vec<GtObject>), String> {
        if !matches!(dict, Value::Dict(_)) {
            return Err(format!(
                "expected a results dict, found a {}",
                dict.type_name()
            ));
        }
        let image_path = match dict.get("image_path") {
            Some(Value::Str(s)) => s.clone(),
            Some(Value::Bytes(b)) => String::from_utf8_lossy(b).into_owned(),
            _ => String::new(),
        };
        let gt_classes = integers(required(dict, "gt_class_ids")?, "gt_class_ids")?;
        let n = gt_classes.len();
        let gt_poses = poses(required(dict, "gt_RTs")?, "gt_RTs")?;
        check_len("gt_RTs", gt_poses.len(), n, "gt_class_ids")?;
        let gt_scales = rows(required(dict, "gt_scales")?, "gt_scales", 3)?;
        check_len("gt_scales", gt_scales.len(), n, "gt_class_ids")?;
        let handles = match dict.get("gt_handle_visibility") {
            None | Some(Value::None) => vec![1; n],
            Some(v) => integers(v, "gt_handle_visibility")?,
        };
        check_len("gt_handle_visibility", handles.len(), n, "gt_class_ids")?;
        let gt_boxes = bboxes(dict, "gt_bboxes", n, "gt_class_ids")?;

        let gt = (0..n)
            .map(|i| GtObject {
                class_id: gt_classes[i],
                pose: gt_poses[i],
                scales: Vector3::from_column_slice(&gt_scales[i]),
                handle_visible: handles[i] != 0,
                bbox: gt_boxes[i],
            })
            .collect();
        Ok((image_path, gt))
    }

    /// Parses one results dict. Missing optional keys: `gt_handle_visibility` (all visible, as
    /// DualPoseNet's evaluator), the boxes (zeros), `image_path` (empty).
    pub fn from_value(dict: &Value) -> Result<Self, String> {
        let (image_path, gt) = Self::ground_truth(dict)?;
        let pred_classes = integers(required(dict, "pred_class_ids")?, "pred_class_ids")?;
        let m = pred_classes.len();
        let scores = numbers(required(dict, "pred_scores")?, "pred_scores")?.0;
        check_len("pred_scores", scores.len(), m, "pred_class_ids")?;
        let pred_poses = poses(required(dict, "pred_RTs")?, "pred_RTs")?;
        check_len("pred_RTs", pred_poses.len(), m, "pred_class_ids")?;
        let pred_scales = rows(required(dict, "pred_scales")?, "pred_scales", 3)?;
        check_len("pred_scales", pred_scales.len(), m, "pred_class_ids")?;
        let pred_boxes = bboxes(dict, "pred_bboxes", m, "pred_class_ids")?;

        let predictions = (0..m)
            .map(|i| PredictedObject {
                class_id: pred_classes[i],
                pose: pred_poses[i],
                scales: Vector3::from_column_slice(&pred_scales[i]),
                score: scores[i],
                bbox: pred_boxes[i],
            })
            .collect();
        Ok(Self {
            image_path,
            gt,
            predictions,
        })
    }

    /// The results dict with the standard keys and numpy dtypes (int32 ids and boxes, float64
    /// poses, scales and scores, int64 handle visibility). Poses that are `None` make that key a
    /// list of 4x4 arrays and `None`s, which every reference evaluator reads.
    pub fn to_value(&self) -> Value {
        let handles: Vec<i64> = self
            .gt
            .iter()
            .map(|g| i64::from(g.handle_visible))
            .collect();
        let scores: Vec<f64> = self.predictions.iter().map(|p| p.score).collect();
        Value::dict([
            ("image_path", Value::Str(self.image_path.clone())),
            (
                "gt_class_ids",
                ints(self.gt.iter().map(|g| g.class_id).collect()),
            ),
            ("gt_bboxes", boxes(self.gt.iter().map(|g| g.bbox).collect())),
            (
                "gt_RTs",
                pose_value(self.gt.iter().map(|g| g.pose).collect()),
            ),
            (
                "gt_scales",
                scales(self.gt.iter().map(|g| g.scales).collect()),
            ),
            (
                "gt_handle_visibility",
                Value::Array(NdArray::from_i64(vec![handles.len()], &handles)),
            ),
            (
                "pred_class_ids",
                ints(self.predictions.iter().map(|p| p.class_id).collect()),
            ),
            (
                "pred_bboxes",
                boxes(self.predictions.iter().map(|p| p.bbox).collect()),
            ),
            (
                "pred_scores",
                Value::Array(NdArray::from_f64(vec![scores.len()], &scores)),
            ),
            (
                "pred_RTs",
                pose_value(self.predictions.iter().map(|p| p.pose).collect()),
            ),
            (
                "pred_scales",
                scales(self.predictions.iter().map(|p| p.scales).collect()),
            ),
        ])
    }
}

/// Poses as the results dicts store them: one `[n, 4, 4]` float64 array, or a list of 4x4
/// arrays and `None`s when a pose is missing.
fn pose_value(poses: Vec<Option<Matrix4<f64>>>) -> Value {
    if poses.iter().all(Option::is_some) {
        let flat: Vec<f64> = poses
            .iter()
            .flatten()
            .flat_map(|m| m.transpose().iter().copied().collect::<Vec<_>>())
            .collect();
        Value::Array(NdArray::from_f64(vec![poses.len(), 4, 4], &flat))
    } else {
        Value::List(
            poses
                .iter()
                .map(|p| match p {
                    Some(m) => {
                        Value::Array(NdArray::from_f64(vec![4, 4], m.transpose().as_slice()))
                    }
                    None => Value::None,
                })
                .collect(),
        )
    }
}

/// Class ids as an int32 array.
fn ints(v: Vec<i64>) -> Value {
    Value::Array(NdArray::from_i32(
        vec![v.len()],
        &v.iter().map(|&x| x as i32).collect::<Vec<_>>(),
    ))
}

/// Boxes as an `[n, 4]` int32 array.
fn boxes(b: Vec<[i64; 4]>) -> Value {
    let flat: Vec<i32> = b.iter().flatten().map(|&x| x as i32).collect();
    Value::Array(NdArray::from_i32(vec![b.len(), 4], &flat))
}

/// Scales as an `[n, 3]` float64 array.
fn scales(s: Vec<Vector3<f64>>) -> Value {
    let flat: Vec<f64> = s.iter().flat_map(|v| [v.x, v.y, v.z]).collect();
    Value::Array(NdArray::from_f64(vec![s.len(), 3], &flat))
}

/// Reads a results pickle holding one dict or a list of dicts.
pub fn read_results_file(path: &Path) -> Result<Vec<FrameResult>, EvalError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| EvalError::Io {
        path: name.clone(),
        source,
    })?;
    let value = dualpose_pickle::from_bytes(&bytes).map_err(|source| EvalError::Pickle {
        path: name.clone(),
        source,
    })?;
    let content = |message: String| EvalError::Content {
        path: name.clone(),
        message,
    };
    match &value {
        Value::List(items) | Value::Tuple(items) => items
            .iter()
            .enumerate()
            .map(|(i, d)| {
                FrameResult::from_value(d).map_err(|m| content(format!("entry {i}: {m}")))
            })
            .collect(),
        dict => Ok(vec![FrameResult::from_value(dict).map_err(content)?]),
    }
}

/// Writes one results dict (protocol 2, as the reference tool chains) atomically.
pub fn write_results_file(path: &Path, frame: &FrameResult) -> Result<(), EvalError> {
    write_value_atomically(path, &frame.to_value())
}

/// Writes a list of results dicts in one file, atomically.
pub fn write_results_list(path: &Path, frames: &[FrameResult]) -> Result<(), EvalError> {
    write_value_atomically(
        path,
        &Value::List(frames.iter().map(FrameResult::to_value).collect()),
    )
}

fn write_value_atomically(path: &Path, value: &Value) -> Result<(), EvalError> {
    let name = path.display().to_string();
    let bytes = dualpose_pickle::to_bytes(value, 2).map_err(|source| EvalError::Pickle {
        path: name.clone(),
        source,
    })?;
    dualpose_io::write_atomically(path, &bytes)
        .map_err(|source| EvalError::Io { path: name, source })
}

/// Every `*.pkl` under `dir` (recursively), sorted by path.
pub fn result_files(dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
    let mut files = Vec::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(folder) = pending.pop() {
        let entries = std::fs::read_dir(&folder).map_err(|source| EvalError::Io {
            path: folder.display().to_string(),
            source,
        })?;
        for entry in entries {
            let entry = entry.map_err(|source| EvalError::Io {
                path: folder.display().to_string(),
                source,
            })?;
            let path = entry.path();
            if path.is_dir() {
                pending.push(path);
            } else if path.extension().is_some_and(|e| e == "pkl") {
                files.push(path);
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(EvalError::NoResults(dir.display().to_string()));
    }
    Ok(files)
}

/// The frames of every result file under `dir`. With `skip_bad`, unreadable files are returned
/// in the second list instead of failing the whole load.
pub fn load_results_dir(
    dir: &Path,
    skip_bad: bool,
) -> Result<(Vec<FrameResult>, Vec<EvalError>), EvalError> {
    let mut frames = Vec::new();
    let mut bad = Vec::new();
    for file in result_files(dir)? {
        match read_results_file(&file) {
            Ok(mut f) => frames.append(&mut f),
            Err(e) if skip_bad => bad.push(e),
            Err(e) => return Err(e),
        }
    }
    Ok((frames, bad))
}
