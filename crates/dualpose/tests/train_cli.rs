//! `dualpose train` and `dualpose export` end to end on generated data: logs, checkpoints, plots,
//! exact resume, NaN handling, refusal to overwrite a run.

use std::path::{Path, PathBuf};
use std::process::Command;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dualpose-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn config(dir: &Path) -> PathBuf {
    let path = dir.join("train.toml");
    std::fs::write(
        &path,
        format!(
            r#"
[data]
cache_dir = "{0}/cache"
batch_size = 4
workers = 2
[data.synthesize]
root = "{0}/data"
style = "real"
images = 40
views_per_scene = 4
train_models = 2
test_models = 1
seed = 2
[[data.train]]
root = "{0}/data"
style = "real"
list = "train_list.txt"
pose_source = "labels"
[data.val]
root = "{0}/data"
style = "real"
list = "holdout_list.txt"
pose_source = "labels"
[data.test]
root = "{0}/data"
style = "real"
detections = "segmentation_results/REAL275"
[model]
preset = "small"
[optim]
lr = 1e-3
lr_decay_steps = 5
max_steps = 12
seed = 1
[checkpoint]
every = 4
keep = 2
[log]
every = 2
[eval]
every = 6
"#,
            dir.display()
        ),
    )
    .unwrap();
    path
}

/// Runs the binary single-threaded (so that floating-point reductions repeat exactly).
fn dualpose(args: &[&str]) -> (bool, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_dualpose"))
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    (output.status.success(), text)
}

fn losses(run: &Path) -> Vec<(u64, f64)> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (v["step"].as_u64().unwrap(), v["loss"].as_f64().unwrap())
        })
        .collect()
}

#[test]
fn training_logs_checkpoints_resumes_exactly_and_stops_on_nan() {
    let dir = temp("e2e");
    let cfg = config(&dir);
    let cfg = cfg.to_str().unwrap();
    let run_a = dir.join("a");
    let (ok, text) = dualpose(&["train", "--config", cfg, "--out", run_a.to_str().unwrap()]);
    assert!(ok, "{text}");
    let a = losses(&run_a);
    assert_eq!(
        a.iter().map(|l| l.0).collect::<Vec<_>>(),
        vec![2, 4, 6, 8, 10, 12]
    );
    assert!(a.iter().all(|l| l.1.is_finite() && l.1 > 0.0));
    let log = std::fs::read_to_string(run_a.join("log.jsonl")).unwrap();
    assert_eq!(
        log.matches("val_loss").count(),
        2,
        "validation at steps 6 and 12"
    );
    let kept: Vec<String> = std::fs::read_dir(run_a.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let mut kept_sorted = kept.clone();
    kept_sorted.sort();
    assert_eq!(
        kept_sorted,
        vec!["step-00000008", "step-00000012"],
        "keep = 2"
    );
    for file in ["model.bpk", "optim.bin", "state.json"] {
        assert!(run_a.join("checkpoints/step-00000012").join(file).is_file());
    }
    assert!(run_a.join("plots/loss.png").is_file());
    let plot = dir.join("again.png");
    let (ok, text) = dualpose(&[
        "plot",
        "--run",
        run_a.to_str().unwrap(),
        "--out",
        plot.to_str().unwrap(),
    ]);
    assert!(
        ok && text.contains("6 logged steps") && plot.is_file(),
        "{text}"
    );
    let (ok, text) = dualpose(&["plot", "--run", dir.to_str().unwrap()]);
    assert!(!ok && text.contains("log.jsonl"), "{text}");
    assert!(
        std::fs::read_to_string(run_a.join("config.toml"))
            .unwrap()
            .contains("max_steps = 12")
    );

    // The same run again without --resume is refused.
    let (ok, text) = dualpose(&["train", "--config", cfg, "--out", run_a.to_str().unwrap()]);
    assert!(!ok && text.contains("--resume"), "{text}");

    // Interrupted at step 6, resumed to 12: the same losses.
    let run_b = dir.join("b");
    let b_dir = run_b.to_str().unwrap();
    let (ok, text) = dualpose(&[
        "train",
        "--config",
        cfg,
        "--out",
        b_dir,
        "--set",
        "optim.max_steps=6",
    ]);
    assert!(ok, "{text}");
    let (ok, text) = dualpose(&["train", "--config", cfg, "--out", b_dir, "--resume"]);
    assert!(ok && text.contains("resuming from"), "{text}");
    let b = losses(&run_b);
    assert_eq!(b.len(), a.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.0, y.0);
        assert!(
            (x.1 - y.1).abs() <= 1e-6 * x.1.abs().max(1.0),
            "step {}: {} vs {}",
            x.0,
            x.1,
            y.1
        );
    }

    // A NaN stops training, keeps the last good checkpoint and says which.
    let run_c = dir.join("c");
    let (ok, text) = dualpose(&[
        "train",
        "--config",
        cfg,
        "--out",
        run_c.to_str().unwrap(),
        "--inject-nan-at",
        "6",
    ]);
    assert!(!ok, "{text}");
    assert!(
        text.contains("at step 6 (batch of cache records ") && text.contains("step-00000004"),
        "{text}"
    );
    assert!(!run_c.join("checkpoints/step-00000006").exists());

    // Export: safetensors with the module paths as names, and the configuration beside it.
    let out = dir.join("m.safetensors");
    let (ok, text) = dualpose(&[
        "export",
        "--checkpoint",
        run_a.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--list",
    ]);
    assert!(ok, "{text}");
    assert!(
        text.contains("encoder.") && text.contains("explicit.") && text.contains("implicit."),
        "{text}"
    );
    assert!(dir.join("m.safetensors.json").is_file());

    // Evaluation: every variant and the baseline, one results pickle per image, reports; a rerun
    // skips finished images.
    let eval_dir = dir.join("eval");
    let eval_args = [
        "eval",
        "--config",
        cfg,
        "--checkpoint",
        run_a.to_str().unwrap(),
        "--images",
        "3",
        "--variants",
        "--refine",
        "--baseline",
        "pca",
        "--set",
        "refine.max_iters=2",
        "--out",
        eval_dir.to_str().unwrap(),
    ];
    let (ok, text) = dualpose(&eval_args);
    assert!(ok, "{text}");
    for variant in ["explicit", "implicit", "refined", "pca"] {
        let results = eval_dir.join(variant).join("results");
        assert_eq!(std::fs::read_dir(&results).unwrap().count(), 3, "{variant}");
        assert!(eval_dir.join(variant).join("report.json").is_file());
        assert!(eval_dir.join(variant).join("report.md").is_file());
        let (ok, metrics) = dualpose(&["metrics", "--results", results.to_str().unwrap()]);
        assert!(ok && metrics.contains("mean"), "{metrics}");
    }
    let summary = std::fs::read_to_string(eval_dir.join("summary.md")).unwrap();
    assert!(
        summary.contains("| pca |") && summary.contains("refinement:"),
        "{summary}"
    );
    let (ok, text) = dualpose(&eval_args);
    assert!(ok && text.contains("already done"), "{text}");
    // The generator's detections are the ground-truth masks: --gt-masks gives the same results.
    let gt_dir = dir.join("eval-gt");
    let (ok, text) = dualpose(&[
        "eval",
        "--config",
        cfg,
        "--checkpoint",
        run_a.to_str().unwrap(),
        "--images",
        "3",
        "--gt-masks",
        "--out",
        gt_dir.to_str().unwrap(),
    ]);
    assert!(ok, "{text}");
    let names = |d: &Path| {
        let mut v: Vec<PathBuf> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "pkl"))
            .collect();
        v.sort();
        v
    };
    for (a, b) in names(&eval_dir.join("explicit/results"))
        .iter()
        .zip(names(&gt_dir.join("explicit/results")).iter())
    {
        let same = std::fs::read(a).unwrap() == std::fs::read(b).unwrap();
        assert!(same, "{} differs", a.display());
    }

    // Inference on one test frame: JSON and the overlay; mismatched and empty inputs are errors.
    let prefix = dir.join("data/Real/test/scene_1/0000");
    let file = |s: &str| format!("{}{s}", prefix.display());
    let overlay = dir.join("overlay.png");
    let (color, depth, mask, meta) = (
        file("_color.png"),
        file("_depth.png"),
        file("_mask.png"),
        file("_meta.txt"),
    );
    let infer = |mask: &str| {
        dualpose(&[
            "infer",
            "--checkpoint",
            run_a.to_str().unwrap(),
            "--color",
            &color,
            "--depth",
            &depth,
            "--mask",
            mask,
            "--meta",
            &meta,
            "--intrinsics",
            "591.0125,590.16775,322.525,244.11084",
            "--overlay",
            overlay.to_str().unwrap(),
        ])
    };
    let (ok, text) = infer(&mask);
    assert!(ok, "{text}");
    let json_start = text.find('[').unwrap();
    let json_end = text.rfind(']').unwrap();
    let objects: serde_json::Value = serde_json::from_str(&text[json_start..=json_end]).unwrap();
    assert!(!objects.as_array().unwrap().is_empty());
    assert_eq!(objects[0]["box_corners"].as_array().unwrap().len(), 8);
    assert!(objects[0]["class"].is_string());
    assert!(overlay.is_file());
    let small_mask = dir.join("small_mask.png");
    dualpose_data::png_io::write_png_u8(&small_mask, 4, 4, 1, &[1; 16]).unwrap();
    let (ok, text) = infer(small_mask.to_str().unwrap());
    assert!(
        !ok && text.contains("small_mask.png") && text.contains("colour image"),
        "{text}"
    );
    let (ok, text) = dualpose(&[
        "infer",
        "--checkpoint",
        run_a.to_str().unwrap(),
        "--color",
        &color,
        "--depth",
        &depth,
        "--mask",
        &mask,
        "--intrinsics",
        "1,2,3",
    ]);
    assert!(!ok && text.contains("fx,fy,cx,cy"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
