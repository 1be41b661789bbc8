//! VI-Net through the training library on generated data: a tiny network (the small preset
//! narrowed to a 16 x 16 grid) trains through the one loop, logs its named terms, writes
//! checkpoints that record its kind, resumes exactly, and refuses what it cannot train; then its
//! translation-and-size network in `ts/`, the same way. The run is evaluated on its own (the
//! `vinet` variant), and its rotation on a DualPoseNet's translation and size.

use std::path::Path;

use burn::prelude::*;
use dualpose_eval::results::{read_results_file, result_files};
use dualpose_train::TsState;
use dualpose_train::evaluate::{EvalRequest, evaluate};
use dualpose_train::{Config, Quiet, TrainOptions, TrainSummary, train};
use dualpose_train::{VINetState, load_vinet};

/// One rayon thread, so that a run and its resumed copy reduce in the same order.
fn single_threaded() {
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
}

/// The tiny VI-Net's `--set` overrides of the shared tiny configuration
/// (`tests/fixtures/configs/tiny-vinet.sets`, which the Python test reads too).
fn tiny() -> Vec<String> {
    include_str!("../../../tests/fixtures/configs/tiny-vinet.sets")
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(str::to_string)
        .collect()
}

fn config(dir: &Path, sets: &[&str]) -> Config {
    let text = include_str!("../../../tests/fixtures/configs/tiny-real.toml")
        .replace("@DIR@", &dir.display().to_string());
    let mut all = tiny();
    all.extend(sets.iter().map(|s| s.to_string()));
    Config::parse(&text, &all).expect("the tiny VI-Net configuration")
}

fn run(config: &Config, dir: &Path, resume: bool) -> dualpose_train::Result<TrainSummary> {
    let options = TrainOptions {
        resume,
        ..TrainOptions::default()
    };
    train(config, dir, &[Device::flex()], options, &Quiet)
}

#[test]
fn vinet_trains_logs_its_terms_checkpoints_its_kind_and_resumes_exactly() {
    single_threaded();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("vinet-training");
    let _ = std::fs::remove_dir_all(&dir);
    let full = config(&dir, &["eval.every=3"]);
    let a = run(&full, &dir.join("a"), false).expect("training");
    assert_eq!(a.steps, 6);
    assert_eq!(
        a.log.iter().map(|l| l.step).collect::<Vec<_>>(),
        [2, 3, 4, 6]
    );
    for line in &a.log {
        let names: Vec<&str> = line.terms.0.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["loss_azimuth", "loss_colatitude", "loss_rotation"]);
        let weighted = 100.0 * (line.terms.0[0].1 + line.terms.0[1].1) + line.terms.0[2].1;
        assert!((line.loss - weighted).abs() <= 1e-4 * line.loss, "{line:?}");
        assert!(line.loss.is_finite() && line.loss > 0.0);
    }
    // Warm-up: the rate rises over the first two steps, then decays along the cosine.
    let rates: Vec<f64> = a.log.iter().map(|l| l.lr).collect();
    assert!(
        rates[0] < rates[1] && rates[1] > rates[2] && rates[2] > rates[3],
        "{rates:?}"
    );
    assert!(a.log.iter().filter(|l| l.val_loss.is_some()).count() == 2);

    let checkpoint = a.checkpoint.clone().expect("a checkpoint");
    let state: VINetState = dualpose_train::checkpoint::read_state_as(&checkpoint).unwrap();
    assert_eq!((state.kind.as_str(), state.header.step), ("vinet", 6));
    assert!(state.header.checksums.contains_key("model.bpk"));
    let (model, _) = load_vinet(&checkpoint, &Device::flex()).expect("the checkpoint loads");
    assert!(burn::module::Module::num_params(&model) > 1000);
    // Export writes VI-Net's weights by their module paths, and its configuration with its kind.
    let exported = dir.join("vinet.safetensors");
    dualpose_train::export::export(&dir.join("a"), &exported, &Device::flex()).expect("export");
    let index = dualpose_train::export::safetensors_index(&exported).unwrap();
    assert!(
        index
            .iter()
            .any(|t| t.name == "backbone.distance.stem.conv.weight" && t.shape == [4, 1, 3, 3]),
        "{index:?}"
    );
    let json = std::fs::read_to_string(dir.join("vinet.safetensors.json")).unwrap();
    assert!(
        json.contains("\"kind\": \"vinet\"") && json.contains("inplane_convs"),
        "{json}"
    );

    // The translation-and-size stage trained after it, in `ts/`, with its own terms.
    let ts = a.stage("ts").expect("the translation-and-size stage");
    assert_eq!(ts.steps, 6);
    for line in &ts.log {
        let names: Vec<&str> = line.terms.0.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["loss_translation", "loss_size"]);
        let sum = line.terms.0[0].1 + line.terms.0[1].1;
        assert!((line.loss - sum).abs() <= 1e-5 * line.loss, "{line:?}");
    }
    let ts_checkpoint = ts.checkpoint.clone().expect("a ts checkpoint");
    assert!(ts_checkpoint.starts_with(dir.join("a").join("ts")));
    let ts_state: TsState = dualpose_train::checkpoint::read_state_as(&ts_checkpoint).unwrap();
    assert_eq!(
        (ts_state.kind.as_str(), ts_state.header.step),
        ("vinet-ts", 6)
    );

    // Three steps, then three more resumed: the same logs as six at once, for both stages.
    let half = config(&dir, &["eval.every=3", "optim.max_steps=3"]);
    let b_dir = dir.join("b");
    run(&half, &b_dir, false).expect("the first half");
    let b = run(&full, &b_dir, true).expect("the resumed half");
    let b_ts = b.stage("ts").expect("the resumed ts stage");
    for (a_log, b_log) in [(&a.log, &b.log), (&ts.log, &b_ts.log)] {
        assert_eq!(b_log.len(), a_log.len());
        for (x, y) in a_log.iter().zip(b_log) {
            assert_eq!(x.step, y.step);
            assert!(
                (x.loss - y.loss).abs() <= 1e-6 * x.loss.abs(),
                "{x:?} vs {y:?}"
            );
            assert_eq!(x.lr, y.lr);
        }
    }
}

#[test]
fn vinet_trains_on_fixed_shares_of_its_sources() {
    single_threaded();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("vinet-shares");
    let _ = std::fs::remove_dir_all(&dir);
    // The same split listed twice (two caches), mixed 75 / 25 as the official CAMERA / REAL.
    let text = include_str!("../../../tests/fixtures/configs/tiny-real.toml")
        .replace("@DIR@", &dir.display().to_string())
        + "\n[[data.train]]\nstyle = \"real\"\nlist = \"train_list.txt\"\npose_source = \"labels\"\n";
    let mut sets = tiny();
    sets.extend(
        [
            "data.shares=[0.75, 0.25]",
            "optim.max_steps=2",
            "vinet.ts.enabled=false",
        ]
        .map(String::from),
    );
    let config = Config::parse(&text, &sets).expect("two sources with shares");
    assert_eq!(config.data.shares, [0.75, 0.25]);
    let summary = run(&config, &dir.join("run"), false).expect("training on the mix");
    assert_eq!(summary.steps, 2);
    assert!(summary.later.is_empty());
    let saved = std::fs::read_to_string(dir.join("run").join("config.toml")).unwrap();
    let saved = Config::parse(&saved, &[]).expect("the saved configuration reads back");
    assert_eq!(saved.data.shares, [0.75, 0.25]);
    for (shares, needle) in [("[0.5, 0.4]", "summing to 1"), ("[1.0]", "2 of them")] {
        let mut sets = sets.clone();
        sets.push(format!("data.shares={shares}"));
        let error = Config::parse(&text, &sets).unwrap_err().to_string();
        assert!(
            error.contains("data.shares") && error.contains(needle),
            "{error}"
        );
    }
}

#[test]
fn both_stages_train_on_two_replicas() {
    single_threaded();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("vinet-replicas");
    let _ = std::fs::remove_dir_all(&dir);
    let config = config(&dir, &["optim.max_steps=2", "log.every=1"]);
    let pair = [Device::flex(), Device::flex()];
    let two = train(
        &config,
        &dir.join("two"),
        &pair,
        TrainOptions::default(),
        &Quiet,
    )
    .expect("two replicas");
    // Each replica normalises over its own share (PyTorch's DataParallel without synchronised
    // batch norm, as the official multi-GPU training), so the losses are not one device's; the
    // two stages train, and the replicas' averaged gradients keep them finite.
    let ts = two.stage("ts").expect("the translation-and-size stage");
    assert_eq!((two.steps, ts.steps), (2, 2));
    for line in two.log.iter().chain(&ts.log) {
        assert!(line.loss.is_finite() && line.loss > 0.0, "{line:?}");
    }
    assert_eq!(two.log.len() + ts.log.len(), 4);
}

#[test]
fn vinet_configurations_are_checked() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("vinet-config");
    let text = include_str!("../../../tests/fixtures/configs/tiny-real.toml")
        .replace("@DIR@", &dir.display().to_string());
    let refuse = |sets: &[&str], needle: &str| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let error = Config::parse(&text, &sets).unwrap_err().to_string();
        assert!(error.contains(needle), "{sets:?}: {error}");
    };
    refuse(&["model.kind=\"vinet\"", "model.grid=24"], "grid");
    refuse(
        &["model.kind=\"vinet\"", "model.n_points=64"],
        "unknown key model.n_points",
    );
    refuse(
        &["model.kind=\"vinet\"", "model.variant=\"early_fusion\""],
        "model.variant",
    );
    refuse(&["model.kind=\"spherenet\""], "model.kind");
    refuse(
        &[
            "model.kind=\"vinet\"",
            "iterative.enabled=true",
            "iterative.start=3",
        ],
        "[iterative]",
    );
    refuse(&["vinet.scale_noise=[1.2, 0.8]"], "scale_noise");
    // The default kind is DualPoseNet, and a VI-Net configuration's DualPoseNet-only uses say so.
    let dualposenet = Config::parse(&text, &[]).unwrap();
    assert_eq!(dualposenet.model.kind(), "dualposenet");
    let vinet = Config::parse(&text, &["model.kind=\"vinet\"".to_string()]).unwrap();
    let error = vinet.model_config().unwrap_err().to_string();
    assert!(error.contains("kind = \"vinet\""), "{error}");
}

#[test]
fn vinet_rotation_is_evaluated_on_dualposenet_translation_and_size() {
    single_threaded();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("vinet-evaluation");
    let _ = std::fs::remove_dir_all(&dir);
    let text = include_str!("../../../tests/fixtures/configs/tiny-real.toml")
        .replace("@DIR@", &dir.display().to_string());
    let dualposenet = Config::parse(&text, &["optim.max_steps=3".to_string()]).unwrap();
    run(&dualposenet, &dir.join("dualposenet"), false).expect("DualPoseNet");
    let vinet = config(&dir, &["optim.max_steps=3"]);
    run(&vinet, &dir.join("vinet"), false).expect("VI-Net");

    let out = dir.join("eval");
    let request = EvalRequest {
        vinet: Some(dir.join("vinet")),
        limit: Some(3),
        out: Some(out.clone()),
        ..EvalRequest::default()
    };
    let device = Device::flex();
    let summary = evaluate(
        &dualposenet,
        &dir.join("dualposenet"),
        &device,
        &request,
        &Quiet,
    )
    .expect("evaluation");
    let names: Vec<&str> = summary.tables.iter().map(|(v, _)| v.name()).collect();
    assert_eq!(names, ["explicit", "vinet"]);
    assert!(summary.summary.contains("| vinet |"), "{}", summary.summary);
    // Each object keeps the explicit translation and size, with VI-Net's rotation.
    let frames = |variant: &str| -> Vec<_> {
        let files = result_files(&out.join(variant).join("results")).unwrap();
        assert_eq!(files.len(), 3, "{variant}");
        files
            .iter()
            .flat_map(|f| read_results_file(f).unwrap())
            .collect()
    };
    let (explicit, rotated) = (frames("explicit"), frames("vinet"));
    let mut compared = 0;
    for (e, v) in explicit.iter().zip(&rotated) {
        for (a, b) in e.predictions.iter().zip(&v.predictions) {
            let (Some(a_pose), Some(b_pose)) = (a.pose, b.pose) else {
                continue;
            };
            assert_eq!(a.scales, b.scales);
            for k in 0..3 {
                assert!((a_pose[(k, 3)] - b_pose[(k, 3)]).abs() < 1e-12);
            }
            let (ra, rb) = (
                a_pose.fixed_view::<3, 3>(0, 0).into_owned(),
                b_pose.fixed_view::<3, 3>(0, 0).into_owned(),
            );
            let scale = |r: &dualpose_geometry::nalgebra::Matrix3<f64>| r.column(0).norm();
            let (sa, sb) = (scale(&ra), scale(&rb));
            assert!((sa - sb).abs() < 1e-5 * sa, "the same diagonal: {sa} {sb}");
            let unit = rb / scale(&rb);
            assert!(
                (unit.transpose() * unit - dualpose_geometry::nalgebra::Matrix3::identity()).norm()
                    < 1e-5
            );
            assert!((unit.determinant() - 1.0).abs() < 1e-5, "a proper rotation");
            assert!((ra - rb).norm() > 1e-6, "VI-Net's own rotation");
            compared += 1;
        }
    }
    assert!(compared > 0);

    // Its checkpoint is a VI-Net's: DualPoseNet's checkpoint there is refused, naming it.
    let wrong = EvalRequest {
        vinet: Some(dir.join("dualposenet")),
        ..request
    };
    let error = evaluate(
        &dualposenet,
        &dir.join("dualposenet"),
        &device,
        &wrong,
        &Quiet,
    )
    .unwrap_err();
    assert!(
        matches!(error.root(), dualpose_train::TrainError::Incompatible { path, message }
            if path.starts_with(dir.join("dualposenet")) && message.contains("VI-Net")),
        "{error:?}"
    );

    // The VI-Net run on its own: its translation and size, its rotation, the vinet variant.
    let own_out = dir.join("eval-own");
    let own = EvalRequest {
        limit: Some(3),
        out: Some(own_out.clone()),
        ..EvalRequest::default()
    };
    let summary = evaluate(&vinet, &dir.join("vinet"), &device, &own, &Quiet).expect("VI-Net");
    let names: Vec<&str> = summary.tables.iter().map(|(v, _)| v.name()).collect();
    assert_eq!(names, ["vinet"]);
    let files = result_files(&own_out.join("vinet").join("results")).unwrap();
    assert_eq!(files.len(), 3);
    let mut posed = 0;
    for frame in files.iter().flat_map(|f| read_results_file(f).unwrap()) {
        for p in &frame.predictions {
            let Some(pose) = p.pose else { continue };
            let r = pose.fixed_view::<3, 3>(0, 0).into_owned();
            let scale = r.column(0).norm();
            assert!(scale > 0.0 && scale.is_finite(), "a diagonal: {scale}");
            assert!((r.determinant() / scale.powi(3) - 1.0).abs() < 1e-4);
            assert!(
                (p.scales.norm() - 1.0).abs() < 1e-6,
                "unit-diagonal extents"
            );
            // Its own translation: near the object's points (the generated scenes lie within
            // a few metres of the camera).
            assert!(pose[(2, 3)] > 0.0 && pose[(2, 3)] < 5.0, "{pose}");
            posed += 1;
        }
    }
    assert!(posed > 0);
    // DualPoseNet's options are refused for it, naming what they are.
    for (request, named) in [
        (
            EvalRequest {
                refine: true,
                ..own.clone()
            },
            "refinement",
        ),
        (
            EvalRequest {
                variants: true,
                ..own.clone()
            },
            "--variants",
        ),
        (
            EvalRequest {
                vinet: Some(dir.join("vinet")),
                ..own.clone()
            },
            "--vinet",
        ),
    ] {
        let error = evaluate(&vinet, &dir.join("vinet"), &device, &request, &Quiet)
            .unwrap_err()
            .to_string();
        assert!(
            error.contains(named) && error.contains("DualPoseNet"),
            "{error}"
        );
    }
}

#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn vinet_trains_on_wgpu() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("vinet-wgpu");
    let _ = std::fs::remove_dir_all(&dir);
    let config = config(&dir, &["optim.max_steps=2", "eval.every=2"]);
    let device = Device::wgpu(burn::tensor::DeviceKind::Cpu);
    let summary = train(
        &config,
        &dir.join("a"),
        &[device],
        TrainOptions::default(),
        &Quiet,
    )
    .expect("training on wgpu");
    assert_eq!(summary.steps, 2);
    assert!(summary.log.iter().all(|l| l.loss.is_finite()));
    let ts = summary.stage("ts").expect("the translation-and-size stage");
    assert_eq!(ts.steps, 2);
    assert!(ts.log.iter().all(|l| l.loss.is_finite()));
    assert!(
        summary
            .log
            .iter()
            .any(|l| l.val_loss.is_some_and(f64::is_finite))
    );
}
