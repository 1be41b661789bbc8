//! Reading and writing the "final results" pickles, and errors that name the file and key.

use std::path::{Path, PathBuf};

use dualpose_eval::EvalError;
use dualpose_eval::results::{
    FrameResult, GtObject, PredictedObject, load_results_dir, read_results_file,
    write_results_file, write_results_list,
};
use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::rotation::rot_y;
use dualpose_geometry::similarity::Similarity;
use dualpose_pickle::{NdArray, Value};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dualpose-eval-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temporary dir");
    dir
}

fn sample() -> FrameResult {
    let p = |t: f64| {
        Some(
            Similarity {
                scale: 0.25,
                rotation: rot_y(t),
                translation: Vector3::new(t, 0.1, 0.9),
            }
            .to_matrix(),
        )
    };
    FrameResult {
        image_path: "data/real/test/scene_2/0003".into(),
        gt: vec![
            GtObject {
                class_id: 6,
                pose: p(0.1),
                scales: Vector3::new(0.6, 0.6, 0.53),
                handle_visible: false,
                bbox: [1, 2, 3, 4],
            },
            GtObject {
                class_id: 1,
                pose: p(0.2),
                scales: Vector3::new(0.4, 0.8, 0.4),
                handle_visible: true,
                bbox: [5, 6, 7, 8],
            },
        ],
        predictions: vec![PredictedObject {
            class_id: 6,
            pose: p(0.15),
            scales: Vector3::new(0.6, 0.6, 0.5),
            score: 0.875,
            bbox: [1, 2, 3, 5],
        }],
    }
}

#[test]
fn results_round_trip_through_files() {
    let dir = temp_dir("round-trip");
    let frame = sample();
    write_results_file(&dir.join("results_0.pkl"), &frame).expect("write");
    assert_eq!(
        read_results_file(&dir.join("results_0.pkl")).expect("read"),
        vec![frame.clone()]
    );

    let mut missing = frame.clone();
    missing.predictions[0].pose = None;
    write_results_list(
        &dir.join("results_list.pkl"),
        &[frame.clone(), missing.clone()],
    )
    .expect("write");
    assert_eq!(
        read_results_file(&dir.join("results_list.pkl")).expect("read"),
        vec![frame, missing]
    );
    let (frames, bad) = load_results_dir(&dir, false).expect("load");
    assert_eq!((frames.len(), bad.len()), (3, 0));
    std::fs::remove_dir_all(&dir).ok();
}

fn write_dict(path: &Path, value: &Value) {
    std::fs::write(path, dualpose_pickle::to_bytes(value, 3).expect("pickle")).expect("write");
}

fn content_error(value: Value) -> String {
    let dir = temp_dir("content");
    let path = dir.join("results_bad.pkl");
    write_dict(&path, &value);
    let message = read_results_file(&path)
        .expect_err("must be rejected")
        .to_string();
    std::fs::remove_dir_all(&dir).ok();
    assert!(message.contains("results_bad.pkl"), "{message}");
    message
}

fn replace(key: &str, new: Value) -> Value {
    let Value::Dict(mut items) = sample().to_value() else {
        unreachable!()
    };
    match new {
        Value::None => items.retain(|(k, _)| k.as_str() != Some(key)),
        v => {
            for item in &mut items {
                if item.0.as_str() == Some(key) {
                    item.1 = v.clone();
                }
            }
        }
    }
    Value::Dict(items)
}

#[test]
fn malformed_results_name_the_key() {
    assert!(content_error(replace("pred_RTs", Value::None)).contains("missing key `pred_RTs`"));
    let mut rt = [0.0f64; 16];
    rt[0] = 1.0;
    rt[5] = 1.0;
    rt[10] = 1.0;
    rt[15] = 0.999;
    let bad_row = Value::Array(NdArray::from_f64(vec![1, 4, 4], &rt));
    let message = content_error(replace("pred_RTs", bad_row));
    assert!(
        message.contains("pred_RTs[0]") && message.contains("[0, 0, 0, 1]"),
        "{message}"
    );
    let short = Value::Array(NdArray::from_f64(vec![1, 3], &[0.5, 0.5, 0.5]));
    assert!(
        content_error(replace("gt_scales", short))
            .contains("`gt_scales` has 1 entries but `gt_class_ids` has 2")
    );
    assert!(
        content_error(replace("gt_class_ids", Value::Str("x".into())))
            .contains("`gt_class_ids` is a str")
    );
    assert!(content_error(Value::List(vec![Value::Int(3)])).contains("entry 0"));
}

#[test]
fn missing_handle_visibility_means_visible_and_empty_predictions_are_fine() {
    let mut value = replace("gt_handle_visibility", Value::None);
    if let Value::Dict(items) = &mut value {
        for item in items.iter_mut() {
            match item.0.as_str() {
                Some("pred_class_ids" | "pred_scores") => {
                    item.1 = Value::Array(NdArray::from_f64(vec![0], &[]))
                }
                Some("pred_RTs") => item.1 = Value::Array(NdArray::from_f64(vec![0, 4, 4], &[])),
                Some("pred_scales") => item.1 = Value::List(Vec::new()),
                Some("pred_bboxes") => item.1 = Value::Array(NdArray::from_i32(vec![0, 4], &[])),
                _ => {}
            }
        }
    }
    let frame = FrameResult::from_value(&value).expect("valid");
    assert!(frame.gt.iter().all(|g| g.handle_visible));
    assert!(frame.predictions.is_empty());
}

#[test]
fn truncated_files_fail_unless_skipped() {
    let dir = temp_dir("skip");
    write_results_file(&dir.join("results_a.pkl"), &sample()).expect("write");
    let bytes = std::fs::read(dir.join("results_a.pkl")).expect("read");
    std::fs::write(dir.join("results_b.pkl"), &bytes[..bytes.len() / 2]).expect("write");
    match load_results_dir(&dir, false) {
        Err(EvalError::Pickle { path, .. }) => assert!(path.ends_with("results_b.pkl"), "{path}"),
        other => panic!("expected a pickle error, got {other:?}"),
    }
    let (frames, bad) = load_results_dir(&dir, true).expect("skipping");
    assert_eq!((frames.len(), bad.len()), (1, 1));
    assert!(bad[0].to_string().contains("truncated"), "{}", bad[0]);
    std::fs::remove_dir_all(&dir).ok();
    assert!(matches!(
        load_results_dir(&temp_dir("empty"), false),
        Err(EvalError::NoResults(_))
    ));
}
