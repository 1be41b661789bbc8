//! DualPoseNet (Iterative) end to end on a generated YCB-style dataset: the first stage stops
//! at `iterative.start`, the second trains from its checkpoint with its own checkpoints and log,
//! an interrupted second stage resumes exactly, a second stage added to a finished first-stage
//! run trains the same, and the evaluation reports the four variants.

use std::path::Path;

use dualpose_train::evaluate::{EvalRequest, evaluate};
use dualpose_train::{Config, Quiet, TrainOptions, train};

fn config(dir: &Path, max_steps: usize) -> Config {
    config_with(dir, max_steps, "", &[])
}

/// [`config`] with the TOML `extra` appended and the `--set` overrides `sets`.
fn config_with(dir: &Path, max_steps: usize, extra: &str, sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::parse(&config_text(dir, max_steps, extra), &sets).expect("the test configuration")
}

/// The text of [`config_with`]: the shared tiny configuration
/// (`tests/fixtures/configs/tiny-ycb-iterative.toml`) with `extra` appended.
fn config_text(dir: &Path, max_steps: usize, extra: &str) -> String {
    let shared = include_str!("../../../tests/fixtures/configs/tiny-ycb-iterative.toml")
        .replace("@DIR@", &dir.display().to_string())
        .replace("@MAX_STEPS@", &max_steps.to_string());
    format!("{shared}\n{extra}\n")
}

fn second_stage_losses(run: &Path) -> Vec<String> {
    std::fs::read_to_string(run.join("iterative/log.jsonl"))
        .expect("second-stage log")
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("json");
            format!(
                "{} {} {} {} {}",
                v["step"], v["loss"], v["add_1"], v["add_2"], v["lr"]
            )
        })
        .collect()
}

/// The refiner of a second-stage checkpoint on a fixed input (the weights files also hold
/// parameter ids, which differ between runs).
fn refiner_output(run: &Path, step: usize) -> Vec<f32> {
    use burn::tensor::{Tensor, TensorData};
    let device = burn::tensor::Device::flex();
    let dir = run.join(format!("iterative/checkpoints/step-{step:08}"));
    let (refiner, state) = dualpose_train::load_refiner(&dir, &device).unwrap();
    let points: Vec<f32> = (0..30).map(|k| (k as f32 * 0.37).sin() * 0.4).collect();
    let feature: Vec<f32> = (0..state.refiner.feature_dim)
        .map(|k| (k as f32 * 0.11).cos())
        .collect();
    let (r, t) = refiner.forward(
        Tensor::from_data(TensorData::new(points, [1, 10, 3]), &device),
        Tensor::from_data(
            TensorData::new(feature, [1, state.refiner.feature_dim]),
            &device,
        ),
    );
    let mut out = r.into_data().try_to_vec::<f32>().unwrap();
    out.extend(t.into_data().try_to_vec::<f32>().unwrap());
    out
}

#[test]
fn the_second_stage_trains_resumes_exactly_and_is_evaluated() {
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
    let dir = tempfile::tempdir().expect("temporary folder");
    let device = burn::tensor::Device::flex();
    let full = config(dir.path(), 12);
    let run_a = dir.path().join("a");
    let a = train(
        &full,
        &run_a,
        std::slice::from_ref(&device),
        TrainOptions::default(),
        &Quiet,
    )
    .unwrap();
    assert_eq!(a.steps, 6, "the first stage stops at iterative.start");
    let second = a.stage("iterative").cloned().expect("second stage");
    assert_eq!(second.steps, 12);
    assert_eq!(second.log.len(), 6);
    assert!(
        run_a
            .join("iterative/checkpoints/step-00000012/model.bpk")
            .is_file()
    );
    let names: Vec<&str> = second.log[0].terms.names().collect();
    assert_eq!(names, ["add_1", "add_2"], "the second stage's own terms");
    assert!(second_stage_losses(&run_a)[0].starts_with("7 "));
    // The cache holds the models the second stage's loss read: the symmetric bowl (class 13)
    // found symmetric about its y axis, the foam brick (21) under the three half turns.
    let models = dualpose_data::models::read_models(&dir.path().join("cache/train-0"))
        .expect("models.json")
        .models;
    assert!(models.len() >= 5, "{:?}", models.keys());
    use dualpose_geometry::symmetry::Symmetry;
    assert_eq!(models[&13].symmetry, Symmetry::Axis { axis: 1 });
    assert_eq!(models[&21].symmetry.rotations().len(), 4);
    assert!(
        models
            .iter()
            .all(|(c, m)| [13, 21].contains(c) == m.symmetry.is_symmetric())
    );

    // A run trained without a second stage gets one with `second_stage_only`: the same
    // second stage as the chained run's.
    let run_c = dir.path().join("c");
    let mut first_only = full.clone();
    first_only.iterative.enabled = false;
    first_only.optim.max_steps = 6;
    let c = train(
        &first_only,
        &run_c,
        std::slice::from_ref(&device),
        TrainOptions::default(),
        &Quiet,
    )
    .unwrap();
    assert!(c.stage("iterative").is_none() && c.steps == 6);
    let second_only = TrainOptions {
        second_stage_only: true,
        ..TrainOptions::default()
    };
    let c = train(
        &full,
        &run_c,
        std::slice::from_ref(&device),
        second_only,
        &Quiet,
    )
    .unwrap();
    assert_eq!(
        c.stage("iterative").cloned().expect("second stage").steps,
        12
    );
    assert_eq!(second_stage_losses(&run_a), second_stage_losses(&run_c));
    assert_eq!(c.log.len(), 6, "the first stage's log, untouched");
    let resolved = std::fs::read_to_string(run_c.join("config.toml")).unwrap();
    assert!(
        resolved.contains("start = 6") && resolved.contains("max_steps = 12"),
        "{resolved}"
    );
    let err = train(
        &first_only,
        &run_c,
        std::slice::from_ref(&device),
        second_only,
        &Quiet,
    )
    .unwrap_err();
    assert!(err.to_string().contains("[iterative] enabled"), "{err}");

    // Stopped after step 9 of the second stage, then resumed to 12: the same losses and weights.
    let run_b = dir.path().join("b");
    let b = train(
        &config(dir.path(), 9),
        &run_b,
        std::slice::from_ref(&device),
        TrainOptions::default(),
        &Quiet,
    )
    .unwrap();
    assert_eq!(
        b.stage("iterative").cloned().expect("second stage").steps,
        9
    );
    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::default()
    };
    let err = train(
        &full,
        &run_b,
        std::slice::from_ref(&device),
        TrainOptions::default(),
        &Quiet,
    )
    .unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    train(&full, &run_b, std::slice::from_ref(&device), resume, &Quiet).unwrap();
    assert_eq!(second_stage_losses(&run_a), second_stage_losses(&run_b));
    assert_eq!(refiner_output(&run_a, 12), refiner_output(&run_b, 12));
    assert_ne!(refiner_output(&run_a, 9), refiner_output(&run_a, 12));

    // A changed [iterative] network does not resume.
    let mut other = config(dir.path(), 15);
    other.iterative.head_widths = vec![16];
    let err = train(
        &other,
        &run_b,
        std::slice::from_ref(&device),
        resume,
        &Quiet,
    )
    .unwrap_err();
    assert!(err.to_string().contains("[iterative]"), "{err}");

    let out = dir.path().join("eval");
    let request = EvalRequest {
        refine: true,
        iterative: true,
        limit: Some(2),
        out: Some(out.clone()),
        ..EvalRequest::default()
    };
    let mut eval_config = full.clone();
    eval_config.refine.max_iters = 2;
    let summary = evaluate(&eval_config, &run_a, &device, &request, &Quiet).unwrap();
    let names: Vec<&str> = summary.tables.iter().map(|(v, _)| v.name()).collect();
    assert_eq!(
        names,
        ["explicit", "refined", "iterative", "refined+iterative"]
    );
    for name in names {
        let report: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(name).join("report.json")).expect("report"),
        )
        .expect("json");
        let auc = report["mean"]["adds_auc"].as_f64().expect("ADD-S AUC");
        assert!((0.0..=100.0).contains(&auc), "{name}: {auc}");
    }
    // The variants side by side, as for NOCS splits.
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(rows.as_array().map(Vec::len), Some(4));
    assert_eq!(rows[2]["variant"], "iterative");
    assert!(
        std::fs::read_to_string(out.join("summary.md"))
            .unwrap()
            .contains("| refined+iterative |")
    );
    // The second stage moved the poses: its report differs from the explicit one.
    let read = |name: &str| std::fs::read_to_string(out.join(name).join("report.json")).unwrap();
    assert_ne!(read("explicit"), read("iterative"));
}

/// The real-data configurations train the paper's system, DualPoseNet (Iterative): each one,
/// pointed at generated data of its layout with the small network and a short schedule, trains
/// its `[iterative]` second stage after the first.
#[test]
fn the_real_data_configs_train_a_second_stage_in_a_short_run() {
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
    let dir = tempfile::tempdir().expect("temporary folder");
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let device = burn::tensor::Device::flex();
    let cases = [
        (
            "ycb_video.toml",
            r#"{ style = "ycb", images = 12, views_per_scene = 4, seed = 3 }"#,
            r#"[{ kind = "ycb", list = "image_sets/train.txt", classes = "image_sets/classes.txt", models = "models" }]"#,
        ),
        (
            "linemod.toml",
            r#"{ style = "linemod", images = 20, seed = 3 }"#,
            r#"[{ kind = "linemod", list = "train", objects = [1, 2, 5, 10, 11] }]"#,
        ),
    ];
    for (file, synthesize, train_sources) in cases {
        let base = dir.path().join(file);
        let sets: Vec<String> = [
            format!("data.root={}", base.join("data").display()),
            format!("data.cache_dir={}", base.join("cache").display()),
            format!("data.synthesize={synthesize}"),
            format!("data.train={train_sources}"),
            "data.batch_size=4".into(),
            "model.preset=small".into(),
            "optim.max_steps=6".into(),
            "iterative.start=3".into(),
            "iterative.loss_points=64".into(),
            "checkpoint.every=3".into(),
        ]
        .into();
        let config = Config::load(&configs.join(file), &sets).expect(file);
        let run = base.join("run");
        let trained = train(
            &config,
            &run,
            std::slice::from_ref(&device),
            TrainOptions::default(),
            &Quiet,
        )
        .unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(
            trained.steps, 3,
            "{file}: the first stage stops at iterative.start"
        );
        let second = trained.stage("iterative").cloned().expect("a second stage");
        assert_eq!(second.steps, 6, "{file}");
        let checkpoint = run.join("iterative/checkpoints/step-00000006");
        assert!(checkpoint.join("model.bpk").is_file(), "{file}");
        // The refiner records how many points it read, which prediction gives it too.
        let state: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(checkpoint.join("state.json")).expect("state"),
        )
        .expect("json");
        assert_eq!(state["input_points"], 64, "{file}");
    }
}

#[test]
fn the_margin_starts_the_second_stage_early_and_its_best_checkpoint_is_evaluated() {
    use dualpose_train::SecondStage;
    use dualpose_train::config::{StageCheckpoint, StageOverrides};
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
    let dir = tempfile::tempdir().expect("temporary folder");
    let device = burn::tensor::Device::flex();
    let val = "[data.val]\nkind = \"ycb\"\nlist = \"image_sets/val.txt\"\n[eval]\nevery = 2\n";
    // A margin of 10 m: the first validation (step 2) is below it.
    let config = config_with(
        dir.path(),
        12,
        val,
        &[
            "iterative.start_margin=10",
            "data.synthesize.holdout_fraction=0.34",
        ],
    );
    let run = dir.path().join("run");
    let summary = train(
        &config,
        &run,
        std::slice::from_ref(&device),
        TrainOptions::default(),
        &Quiet,
    )
    .unwrap();
    assert_eq!(
        summary.steps, 2,
        "the first stage ends at the first validation"
    );
    let second = summary.stage("iterative").cloned().expect("second stage");
    assert_eq!(
        second.steps, 12,
        "the second stage trains the rest of the run"
    );
    assert!(run.join("iterative/start.json").is_file());
    // The second stage validates (the ADD(-S) after its last iteration) and keeps its best.
    let validated: Vec<f64> = second.log.iter().filter_map(|l| l.val_loss).collect();
    assert_eq!(validated.len(), 5, "steps 4, 6, 8, 10 and 12");
    assert!(
        validated.iter().all(|v| v.is_finite() && *v > 0.0),
        "{validated:?}"
    );
    let best = run.join("iterative/checkpoints/best");
    assert!(best.join("state.json").is_file());
    // A resumed run keeps the early start: nothing is left to train.
    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::default()
    };
    let again = train(&config, &run, std::slice::from_ref(&device), resume, &Quiet).unwrap();
    assert_eq!(again.steps, 2);
    assert_eq!(
        again
            .stage("iterative")
            .cloned()
            .expect("second stage")
            .log
            .len(),
        second.log.len()
    );
    // Prediction takes the best checkpoint by default, the newest when asked.
    let first = run.join("checkpoints/step-00000002");
    let lowest = validated.iter().copied().fold(f64::INFINITY, f64::min);
    let best_step = second
        .log
        .iter()
        .find(|l| l.val_loss == Some(lowest))
        .map(|l| l.step)
        .expect("the best line");
    let load = |checkpoint| {
        let overrides = StageOverrides {
            checkpoint,
            ..StageOverrides::default()
        };
        SecondStage::load(&first, overrides, &device).expect("second stage")
    };
    assert_eq!(load(StageCheckpoint::Best).step, best_step);
    assert_eq!(load(StageCheckpoint::Best).dir, best);
    assert_eq!(load(StageCheckpoint::Last).step, 12);
    // A margin needs a validation split.
    let err = Config::parse(
        &config_text(dir.path(), 12, ""),
        &["iterative.start_margin=0.01".into()],
    )
    .unwrap_err();
    assert!(err.to_string().contains("[data.val]"), "{err}");
}

/// Issue 39's options together on the tiny dataset: per-object heads, the invariant loss of
/// the symmetric objects and 100 model points drawn anew for every item of the second stage.
/// Training runs both stages (a second run repeats the first's losses), the checkpoint records
/// the object count, evaluation passes each object's label to the network, and a plain
/// first-stage network evaluates as before.
#[test]
fn the_object_input_the_invariant_loss_and_drawn_model_points_train_and_evaluate() {
    let dir = tempfile::tempdir().expect("temporary folder");
    let device = burn::tensor::Device::flex();
    let sets = [
        "model.object_input=\"heads\"",
        "optim.symmetry=\"invariant\"",
        "iterative.model_points=100",
    ];
    let full = config_with(dir.path(), 9, "", &sets);
    let run = |name: &str| {
        let out = dir.path().join(name);
        train(
            &full,
            &out,
            std::slice::from_ref(&device),
            TrainOptions::default(),
            &Quiet,
        )
        .unwrap();
        out
    };
    let (a, b) = (run("a"), run("b"));
    assert_eq!(second_stage_losses(&a), second_stage_losses(&b));
    let state = dualpose_train::checkpoint::read_state(&a.join("checkpoints/step-00000006"))
        .expect("state");
    assert_eq!(state.model.objects, 22, "YCB-Video labels 1..21");
    let request = EvalRequest {
        iterative: true,
        limit: Some(2),
        out: Some(dir.path().join("eval")),
        ..EvalRequest::default()
    };
    let summary = evaluate(&full, &a, &device, &request, &Quiet).unwrap();
    assert_eq!(summary.tables.len(), 2);
    // The ONNX graph has no object input: the export is refused, naming the checkpoint.
    let first = a.join("checkpoints/step-00000006");
    let err = dualpose_train::export::export_onnx(
        dualpose_train::export::OnnxSource::Checkpoint(&first),
        &dir.path().join("model.onnx"),
        None,
        &device,
    )
    .unwrap_err();
    assert!(err.to_string().contains("object_input"), "{err}");
    assert!(!dir.path().join("model.onnx").exists());
    // A cache prepared before the pool existed has nothing to draw from: the error names the key.
    let models = dir.path().join("cache/train-0/models.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&models).unwrap()).unwrap();
    for model in json["models"].as_object_mut().unwrap().values_mut() {
        model.as_object_mut().unwrap().remove("pool");
    }
    std::fs::write(&models, json.to_string()).unwrap();
    let err = train(
        &full,
        &dir.path().join("c"),
        std::slice::from_ref(&device),
        TrainOptions::default(),
        &Quiet,
    )
    .unwrap_err();
    assert!(err.to_string().contains("iterative.model_points"), "{err}");
}
