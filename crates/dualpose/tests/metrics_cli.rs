//! End to end: `dualpose metrics` on the committed numpy-written result pickles.

use std::path::{Path, PathBuf};
use std::process::Command;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/results")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dualpose-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temporary dir");
    dir
}

fn dualpose(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dualpose"))
        .args(args)
        .output()
        .expect("run dualpose")
}

fn mean_of(reference: &serde_json::Value, key: &str, path: &[usize]) -> f64 {
    let mut v = &reference[key].as_array().expect("rows")[6];
    for &i in path {
        v = &v[i];
    }
    100.0 * v.as_f64().expect("number")
}

#[test]
fn metrics_report_matches_the_reference_numbers() {
    let out = temp_dir("report");
    let json = out.join("report.json");
    let run = dualpose(&[
        "metrics",
        "--results",
        &fixtures().display().to_string(),
        "--json",
        &json.display().to_string(),
    ]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("12 images, 3D IoU: legacy") && stdout.contains("mug"),
        "{stdout}"
    );

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("report")).expect("json");
    for key in [
        "iou_mode",
        "num_images",
        "classes",
        "nocs",
        "combined",
        "per_class",
    ] {
        assert!(report.get(key).is_some(), "missing {key}");
    }
    assert_eq!(report["num_images"], 12);
    assert_eq!(report["classes"].as_array().map(Vec::len), Some(6));
    let reference: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures().join("reference_metrics.json")).expect("reference"),
    )
    .expect("json");
    let legacy = &reference["legacy"];
    let close = |a: &serde_json::Value, b: f64| (a.as_f64().expect("number") - b).abs() < 1e-9;
    let nocs = &report["nocs"];
    assert!(close(&nocs["iou25"], mean_of(legacy, "iou_aps", &[25])));
    assert!(close(&nocs["iou50"], mean_of(legacy, "iou_aps", &[50])));
    assert!(close(&nocs["iou75"], mean_of(legacy, "iou_aps", &[75])));
    assert!(close(
        &nocs["5deg2cm"],
        mean_of(legacy, "pose_aps", &[5, 4])
    ));
    assert!(close(
        &nocs["5deg5cm"],
        mean_of(legacy, "pose_aps", &[5, 10])
    ));
    assert!(close(
        &nocs["10deg2cm"],
        mean_of(legacy, "pose_aps", &[10, 4])
    ));
    assert!(close(
        &nocs["10deg5cm"],
        mean_of(legacy, "pose_aps", &[10, 10])
    ));
    let combined = &report["combined"];
    assert!(close(
        &combined["iou75_5deg_5pct"],
        mean_of(legacy, "combined_aps", &[2, 0, 0])
    ));
    assert!(close(
        &combined["iou50_10deg_20pct"],
        mean_of(legacy, "combined_aps", &[1, 1, 2])
    ));
    assert!(report["per_class"]["laptop"]["nocs"]["iou50"].is_number());
    let curves = json.with_extension("curves.png");
    assert!(
        std::fs::metadata(&curves)
            .map(|m| m.len() > 1000)
            .unwrap_or(false),
        "curves PNG written"
    );

    // The fixed IoU is stricter than the legacy one on the same results.
    let fixed_json = out.join("fixed.json");
    let run = dualpose(&[
        "metrics",
        "--results",
        &fixtures().display().to_string(),
        "--iou",
        "fixed",
        "--json",
        &fixed_json.display().to_string(),
    ]);
    assert!(run.status.success());
    let fixed: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&fixed_json).expect("report")).expect("json");
    assert_eq!(fixed["iou_mode"], "fixed");
    assert!(close(
        &fixed["nocs"]["iou50"],
        mean_of(&reference["fixed"], "iou_aps", &[50])
    ));
    assert!(fixed["nocs"]["iou50"].as_f64() < nocs["iou50"].as_f64());
    std::fs::remove_dir_all(&out).ok();
}

fn copy_fixtures(to: &Path) {
    for entry in std::fs::read_dir(fixtures()).expect("fixtures") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "pkl") {
            std::fs::copy(&path, to.join(path.file_name().expect("name"))).expect("copy");
        }
    }
}

#[test]
fn a_truncated_pickle_fails_the_command_unless_skipped() {
    let dir = temp_dir("bad");
    copy_fixtures(&dir);
    let good = std::fs::read(dir.join("results_0000.pkl")).expect("read");
    std::fs::write(dir.join("results_9999.pkl"), &good[..good.len() - 7]).expect("write");
    let results = dir.display().to_string();
    let curves = dir.join("c.png").display().to_string();
    let run = dualpose(&["metrics", "--results", &results, "--curves", &curves]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("results_9999.pkl") && stderr.contains("truncated"),
        "{stderr}"
    );

    let run = dualpose(&[
        "metrics",
        "--results",
        &results,
        "--curves",
        &curves,
        "--skip-bad",
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stderr).contains("skipped"));
    assert!(String::from_utf8_lossy(&run.stdout).contains("12 images"));

    let run = dualpose(&["metrics", "--results", &results, "--iou", "bogus"]);
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("bogus"));
    std::fs::remove_dir_all(&dir).ok();
}
