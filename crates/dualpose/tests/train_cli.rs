//! The `dualpose` commands end to end on generated data: train, plot, export, eval and infer
//! through the binary, a second `train` on a busy run folder, and argument errors. The libraries
//! behind them are tested in process in `dualpose-train`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dualpose-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The shared tiny configuration (`tests/fixtures/configs/tiny-real.toml`), written into `dir`.
fn config(dir: &Path) -> PathBuf {
    let path = dir.join("train.toml");
    let text = include_str!("../../../tests/fixtures/configs/tiny-real.toml")
        .replace("@DIR@", &dir.display().to_string());
    std::fs::write(&path, text).unwrap();
    path
}

fn dualpose(args: &[&str]) -> (bool, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_dualpose"))
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    (output.status.success(), text)
}

#[test]
fn train_plot_export_eval_and_infer_through_the_binary() {
    let dir = temp("e2e");
    let cfg = config(&dir);
    let cfg = cfg.to_str().unwrap();
    let run = dir.join("run");
    let run_s = run.to_str().unwrap();
    let (ok, text) = dualpose(&["train", "--config", cfg, "--out", run_s]);
    assert!(ok && text.contains("done: 6 steps"), "{text}");
    // Not a terminal: plain progress lines with the losses.
    assert!(
        text.contains("first stage 6/6 steps") && text.contains("step 6/6, loss "),
        "{text}"
    );
    // --second-stage reaches the library: this configuration has no [iterative] section.
    let (ok, text) = dualpose(&["train", "--config", cfg, "--out", run_s, "--second-stage"]);
    assert!(!ok && text.contains("[iterative] enabled = true"), "{text}");
    let (ok, text) = dualpose(&["plot", "--run", run_s]);
    assert!(ok && text.contains("3 logged steps"), "{text}");

    let out = dir.join("m.safetensors");
    let (ok, text) = dualpose(&[
        "export",
        "--checkpoint",
        run_s,
        "--out",
        out.to_str().unwrap(),
        "--list",
    ]);
    assert!(
        ok && text.contains("encoder.") && text.contains("implicit."),
        "{text}"
    );

    let (ok, text) = dualpose(&[
        "eval",
        "--config",
        cfg,
        "--checkpoint",
        run_s,
        "--images",
        "2",
        "--variants",
        "--baseline",
        "pca",
    ]);
    assert!(ok && text.contains("| pca |"), "{text}");
    let results = run.join("eval/test/explicit/results");
    assert_eq!(std::fs::read_dir(&results).unwrap().count(), 2);
    let (ok, metrics) = dualpose(&["metrics", "--results", results.to_str().unwrap()]);
    assert!(ok && metrics.contains("mean"), "{metrics}");

    let prefix = dir.join("data/Real/test/scene_1/0000");
    let file = |s: &str| format!("{}{s}", prefix.display());
    let overlay = dir.join("overlay.png");
    // `dualpose infer` on the frame with `depth`, with `--depth-scale` when given.
    let infer_with = |depth: &Path, scale: Option<&str>| {
        let (color, mask, meta) = (file("_color.png"), file("_mask.png"), file("_meta.txt"));
        let mut args = vec!["infer", "--checkpoint", run_s, "--color", &color];
        args.extend(["--depth", depth.to_str().unwrap()]);
        if let Some(scale) = scale {
            args.extend(["--depth-scale", scale]);
        }
        args.extend(["--mask", &mask, "--meta", &meta]);
        args.extend(["--intrinsics", "591.0125,590.16775,322.525,244.11084"]);
        args.extend(["--overlay", overlay.to_str().unwrap()]);
        dualpose(&args)
    };
    let objects_of = |text: &str| -> serde_json::Value {
        serde_json::from_str(&text[text.find('[').unwrap()..=text.rfind(']').unwrap()]).unwrap()
    };
    let depth_png = PathBuf::from(file("_depth.png"));
    let (ok, text) = infer_with(&depth_png, None);
    assert!(ok, "{text}");
    let objects = objects_of(&text);
    assert_eq!(objects[0]["box_corners"].as_array().unwrap().len(), 8);
    assert!(overlay.is_file());

    // The same depth in YCB-Video's 0.1 mm units, read with --depth-scale 0.1: the same poses.
    let depth = dualpose_data::nocs::read_depth(&depth_png, true).unwrap();
    assert!(
        depth.millimetres.iter().all(|&d| d <= 6553),
        "fits 0.1 mm units"
    );
    let tenths: Vec<u16> = depth.millimetres.iter().map(|&d| d * 10).collect();
    let tenths_png = dir.join("depth-tenths.png");
    dualpose_data::png_io::write_png_u16(&tenths_png, depth.width, depth.height, &tenths).unwrap();
    let (ok, scaled) = infer_with(&tenths_png, Some("0.1"));
    assert!(ok, "{scaled}");
    assert_eq!(
        objects_of(&scaled),
        objects,
        "0.1 mm units read with --depth-scale 0.1"
    );
    let (ok, text) = infer_with(&tenths_png, Some("0"));
    assert!(
        !ok && text.contains("--depth-scale") && text.contains("millimetres per depth unit"),
        "{text}"
    );

    // Two replicas on the one CPU device; an index the backend lacks, and a batch that does not
    // split, are errors naming them.
    let pair = dir.join("pair");
    let pair_s = pair.to_str().unwrap();
    let (ok, text) = dualpose(&[
        "train",
        "--config",
        cfg,
        "--out",
        pair_s,
        "--devices",
        "0,0",
    ]);
    assert!(
        ok && text.contains("2 replicas") && text.contains("done: 6 steps"),
        "{text}"
    );
    let resolved = std::fs::read_to_string(pair.join("config.toml")).unwrap();
    let table: toml::Table = resolved.parse().unwrap();
    assert_eq!(
        table["train"]["devices"].as_array().unwrap().len(),
        2,
        "{resolved}"
    );
    let (ok, text) = dualpose(&["train", "--config", cfg, "--out", pair_s, "--devices", "1"]);
    assert!(
        !ok && text.contains("--devices 1") && text.contains("1 device(s)"),
        "{text}"
    );
    let (ok, text) = dualpose(&["train", "--config", cfg, "--devices", "0,0,0"]);
    assert!(!ok && text.contains("train.devices"), "{text}");

    // Argument errors are reported when parsing.
    let (ok, text) = dualpose(&["train", "--config", cfg, "--backend", "cuda"]);
    assert!(
        !ok && text.contains("cuda") && text.contains("possible values"),
        "{text}"
    );
    let (ok, text) = dualpose(&[
        "infer",
        "--checkpoint",
        run_s,
        "--color",
        "c",
        "--depth",
        "d",
        "--mask",
        "m",
        "--intrinsics",
        "1,2,3",
    ]);
    assert!(!ok && text.contains("fx,fy,cx,cy"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_second_train_on_a_busy_run_folder_is_refused() {
    let dir = temp("lock");
    let cfg = config(&dir);
    let run = dir.join("run");
    let mut first = Command::new(env!("CARGO_BIN_EXE_dualpose"))
        .args(["train", "--config", cfg.to_str().unwrap(), "--out"])
        .arg(&run)
        .args(["--set", "optim.max_steps=100000"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until the first process holds the lock (its pid is in the lock file).
    let lock = run.join(".lock");
    let start = Instant::now();
    while std::fs::read_to_string(&lock).map_or(true, |t| t.trim() != first.id().to_string()) {
        assert!(start.elapsed() < Duration::from_secs(120), "no lock taken");
        std::thread::sleep(Duration::from_millis(50));
    }
    let (ok, text) = dualpose(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
    ]);
    let _ = first.kill();
    let _ = first.wait();
    assert!(
        !ok && text.contains(&run.display().to_string())
            && text.contains(&format!("process {}", first.id())),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
