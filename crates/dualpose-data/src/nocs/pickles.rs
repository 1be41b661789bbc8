//! The writers of the NOCS pickles whose readers are in [`super`]: SPD's `_label.pkl`
//! ([`super::read_label`]) and DualPoseNet's segmentation results
//! ([`super::read_detections`]), as numpy would write them (protocol 3).

use std::path::Path;

use dualpose_geometry::similarity::Similarity;
use dualpose_pickle::{NdArray, Value};

use crate::{DataError, write_atomically};

/// One annotated object of a frame, as both pickles record it.
#[derive(Debug, Clone, PartialEq)]
pub struct AnnotatedObject {
    /// NOCS class id.
    pub class_id: u8,
    /// Its id in the instance mask.
    pub instance_id: i64,
    /// Its model's name.
    pub model: String,
    /// `[y1, x1, y2, x2]` of its visible pixels.
    pub bbox: [i32; 4],
    /// Object to OpenCV camera: scale (the metric box diagonal), rotation, translation.
    pub pose: Similarity,
    /// The model's unit-diagonal extents.
    pub extents: [f64; 3],
    /// Whether a mug's handle is visible.
    pub handle_visible: bool,
}

/// One detection of a segmentation-results pickle.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectedObject {
    /// Predicted NOCS class id.
    pub class_id: i32,
    /// Confidence.
    pub score: f64,
    /// Row-major mask of the frame.
    pub mask: Vec<bool>,
}

fn f32_array(shape: Vec<usize>, values: impl IntoIterator<Item = f64>) -> Value {
    let v: Vec<f32> = values.into_iter().map(|x| x as f32).collect();
    Value::Array(NdArray::from_f32(shape, &v))
}

fn i32_array(shape: Vec<usize>, values: impl IntoIterator<Item = i32>) -> Value {
    Value::Array(NdArray::from_i32(
        shape,
        &values.into_iter().collect::<Vec<_>>(),
    ))
}

fn i64_array(shape: Vec<usize>, values: impl IntoIterator<Item = i64>) -> Value {
    Value::Array(NdArray::from_i64(
        shape,
        &values.into_iter().collect::<Vec<_>>(),
    ))
}

/// The 16 entries of a pose's 4x4 matrix, row by row.
fn pose_values(pose: &Similarity) -> Vec<f64> {
    let m = pose.to_matrix();
    (0..4)
        .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
        .collect()
}

/// `[y1, x1, y2, x2]` (exclusive ends) of a row-major mask `width` wide; zeros for an empty one.
pub fn mask_bbox(mask: &[bool], width: usize) -> [i32; 4] {
    let mut b = [i32::MAX, i32::MAX, i32::MIN, i32::MIN];
    for (index, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
        let (y, x) = ((index / width) as i32, (index % width) as i32);
        b = [b[0].min(y), b[1].min(x), b[2].max(y + 1), b[3].max(x + 1)];
    }
    if b[0] == i32::MAX { [0; 4] } else { b }
}

/// SPD's `_label.pkl` dict of a frame's objects.
pub fn label_value(objects: &[AnnotatedObject]) -> Value {
    let n = objects.len();
    let ints = |values: Vec<i64>| Value::List(values.into_iter().map(Value::Int).collect());
    let rotations = objects.iter().flat_map(|o| {
        let r = o.pose.rotation;
        (0..3).flat_map(move |i| (0..3).map(move |j| r[(i, j)]))
    });
    Value::dict([
        (
            "class_ids",
            ints(objects.iter().map(|o| i64::from(o.class_id)).collect()),
        ),
        (
            "instance_ids",
            ints(objects.iter().map(|o| o.instance_id).collect()),
        ),
        (
            "model_list",
            Value::List(
                objects
                    .iter()
                    .map(|o| Value::Str(o.model.clone()))
                    .collect(),
            ),
        ),
        (
            "bboxes",
            i32_array(vec![n, 4], objects.iter().flat_map(|o| o.bbox)),
        ),
        (
            "scales",
            f32_array(vec![n], objects.iter().map(|o| o.pose.scale)),
        ),
        ("rotations", f32_array(vec![n, 3, 3], rotations)),
        (
            "translations",
            f32_array(
                vec![n, 3],
                objects
                    .iter()
                    .flat_map(|o| o.pose.translation.iter().copied().collect::<Vec<_>>()),
            ),
        ),
        (
            "size",
            f32_array(vec![n, 3], objects.iter().flat_map(|o| o.extents)),
        ),
        (
            "poses",
            f32_array(
                vec![n, 4, 4],
                objects.iter().flat_map(|o| pose_values(&o.pose)),
            ),
        ),
        (
            "handle_visibility",
            i64_array(vec![n], objects.iter().map(|o| i64::from(o.handle_visible))),
        ),
    ])
}

/// DualPoseNet's segmentation-results dict of a test frame `width` x `height`: its ground truth
/// and its detections (masks stacked as `(H, W, M)`).
pub fn segmentation_value(
    image_path: String,
    image_id: i64,
    objects: &[AnnotatedObject],
    detections: &[DetectedObject],
    width: usize,
    height: usize,
) -> Value {
    let (n, m) = (objects.len(), detections.len());
    let gt_poses: Vec<f64> = objects.iter().flat_map(|o| pose_values(&o.pose)).collect();
    let gt_scales: Vec<f64> = objects.iter().flat_map(|o| o.extents).collect();
    let mut masks = vec![false; width * height * m];
    for (k, d) in detections.iter().enumerate() {
        for (p, &on) in d.mask.iter().enumerate() {
            masks[p * m + k] = on;
        }
    }
    Value::dict([
        ("image_path", Value::Str(image_path)),
        ("image_id", Value::Int(image_id)),
        (
            "gt_class_ids",
            i32_array(vec![n], objects.iter().map(|o| i32::from(o.class_id))),
        ),
        (
            "gt_bboxes",
            i32_array(vec![n, 4], objects.iter().flat_map(|o| o.bbox)),
        ),
        (
            "gt_RTs",
            Value::Array(NdArray::from_f64(vec![n, 4, 4], &gt_poses)),
        ),
        (
            "gt_scales",
            Value::Array(NdArray::from_f64(vec![n, 3], &gt_scales)),
        ),
        (
            "gt_handle_visibility",
            i64_array(vec![n], objects.iter().map(|o| i64::from(o.handle_visible))),
        ),
        (
            "pred_class_ids",
            i32_array(vec![m], detections.iter().map(|d| d.class_id)),
        ),
        (
            "pred_scores",
            f32_array(vec![m], detections.iter().map(|d| d.score)),
        ),
        (
            "pred_bboxes",
            i32_array(
                vec![m, 4],
                detections.iter().flat_map(|d| mask_bbox(&d.mask, width)),
            ),
        ),
        (
            "pred_masks",
            Value::Array(NdArray::from_bool(vec![height, width, m], &masks)),
        ),
    ])
}

/// Writes `value` to `path` as a protocol-3 pickle, atomically.
pub fn write_pickle(path: &Path, value: &Value) -> Result<(), DataError> {
    let bytes = dualpose_pickle::to_bytes(value, 3)
        .map_err(|e| DataError::format(path, format!("encoding the pickle: {e}")))?;
    write_atomically(path, &bytes)
}
