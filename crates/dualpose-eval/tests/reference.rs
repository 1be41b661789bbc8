//! The evaluator against reference numbers on numpy-written result pickles
//! (`scripts/make_results_fixtures.py`; expected values in `reference_metrics.json`, computed by
//! the DualPoseNet evaluator's semantics under numpy, see its `note`).

use std::path::PathBuf;

use dualpose_eval::nocs::{EvalOptions, NocsEvaluator, NocsMetrics};
use dualpose_eval::results::load_results_dir;
use dualpose_geometry::iou::IouMode;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/results")
}

fn evaluate(mode: IouMode) -> NocsMetrics {
    let (frames, bad) = load_results_dir(&fixtures(), false).expect("fixture results");
    assert!(bad.is_empty());
    assert_eq!(frames.len(), 12);
    let mut evaluator = NocsEvaluator::new(EvalOptions {
        iou_mode: mode,
        ..EvalOptions::default()
    });
    for frame in &frames {
        evaluator.add(frame);
    }
    evaluator.finish()
}

fn numbers(value: &serde_json::Value) -> Vec<f64> {
    match value {
        serde_json::Value::Array(items) => items.iter().flat_map(numbers).collect(),
        serde_json::Value::Number(n) => vec![n.as_f64().expect("number")],
        other => panic!("unexpected {other}"),
    }
}

fn compare(name: &str, got: &[f64], expected: &[f64]) {
    assert_eq!(got.len(), expected.len(), "{name}: length");
    let mut worst = 0.0f64;
    for (i, (g, e)) in got.iter().zip(expected).enumerate() {
        assert!((g - e).abs() < 1e-9, "{name}[{i}]: {g} vs reference {e}");
        worst = worst.max((g - e).abs());
    }
    eprintln!("{name}: {} values, max deviation {worst:e}", got.len());
}

#[test]
fn matches_the_reference_evaluator_on_fixture_pickles() {
    let text =
        std::fs::read_to_string(fixtures().join("reference_metrics.json")).expect("reference file");
    let reference: serde_json::Value = serde_json::from_str(&text).expect("json");
    for (mode, key) in [(IouMode::Legacy, "legacy"), (IouMode::Fixed, "fixed")] {
        let metrics = evaluate(mode);
        let rows: Vec<_> = metrics
            .per_class
            .iter()
            .map(|(_, a)| a)
            .chain([&metrics.mean])
            .collect();
        let iou: Vec<f64> = rows.iter().flat_map(|a| a.iou.clone()).collect();
        let pose: Vec<f64> = rows
            .iter()
            .flat_map(|a| a.pose.iter().flatten().copied().collect::<Vec<_>>())
            .collect();
        let combined: Vec<f64> = rows
            .iter()
            .flat_map(|a| {
                a.combined
                    .iter()
                    .flatten()
                    .flatten()
                    .copied()
                    .collect::<Vec<_>>()
            })
            .collect();
        compare(
            &format!("{key} iou"),
            &iou,
            &numbers(&reference[key]["iou_aps"]),
        );
        compare(
            &format!("{key} pose"),
            &pose,
            &numbers(&reference[key]["pose_aps"]),
        );
        compare(
            &format!("{key} combined"),
            &combined,
            &numbers(&reference[key]["combined_aps"]),
        );
    }
}
