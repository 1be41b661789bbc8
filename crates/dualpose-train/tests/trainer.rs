//! The training library end to end, in process, on generated data: the trainer (logs,
//! checkpoints, plots, exact resume, NaN stops, the run-folder lock), export, the NOCS and the
//! instance-level evaluators, and inference on a frame.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use dualpose_data::png_io::{write_png_u8, write_png_u16};
use dualpose_model::infer::InferConfig;
use dualpose_model::refine::RefineConfig;
use dualpose_model::{DualPoseNetConfig, PoseInput};
use dualpose_train::config::{LinemodSplit, LinemodTest, TestSection, YcbTest};
use dualpose_train::evaluate::{
    Baseline, EvalRequest, InstanceEval, Variant, evaluate, refuse_nocs_options,
};
use dualpose_train::export::{export, safetensors_index};
use dualpose_train::infer::{FrameInput, infer_frame};
use dualpose_train::predict::Predictor;
use dualpose_train::{Config, Quiet, TrainError, TrainOptions, TrainSummary, train};

/// One rayon thread for every test of this binary, so that floating-point reductions repeat
/// exactly between a run and its resumed copy.
fn single_threaded() {
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
}

/// The shared tiny configuration (`tests/fixtures/configs/tiny-real.toml`) in `dir`.
fn config_text(dir: &Path) -> String {
    include_str!("../../../tests/fixtures/configs/tiny-real.toml")
        .replace("@DIR@", &dir.display().to_string())
}

/// What this binary's runs set beyond the shared configuration.
const TRAINER_SETS: [&str; 6] = [
    "optim.lr_decay_steps=5",
    "optim.max_steps=12",
    "optim.seed=1",
    "checkpoint.every=4",
    "checkpoint.keep=2",
    "eval.every=6",
];

fn config(dir: &Path, sets: &[&str]) -> Config {
    let sets: Vec<String> = TRAINER_SETS
        .iter()
        .chain(sets)
        .map(|s| s.to_string())
        .collect();
    Config::parse(&config_text(dir), &sets).expect("the test configuration")
}

fn run(config: &Config, dir: &Path, options: TrainOptions) -> dualpose_train::Result<TrainSummary> {
    train(config, dir, &[Device::flex()], options, &Quiet)
}

fn losses(summary: &TrainSummary) -> Vec<(usize, f64)> {
    summary.log.iter().map(|l| (l.step, l.loss)).collect()
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// The run every scenario below starts from: the test configuration trained once to step 12
/// in `<dir>/a` (generating the dataset and the caches in `<dir>`), shared by the tests of
/// this binary.
struct Trained {
    dir: PathBuf,
    base: Config,
    run_a: PathBuf,
    a: TrainSummary,
}

/// Runs this binary's tests one at a time. Seeded initialisation (`init_seeded`) and the tests'
/// own random tensors draw from the CPU backend's one process-wide generator, so a test
/// initialising a network while another draws would get other weights than its twin run.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn trained() -> &'static Trained {
    static TRAINED: std::sync::OnceLock<Trained> = std::sync::OnceLock::new();
    TRAINED.get_or_init(|| {
        single_threaded();
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("trainer-scenarios");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let base = config(&dir, &[]);
        let run_a = dir.join("a");
        let a = run(&base, &run_a, TrainOptions::default()).unwrap();
        Trained {
            dir,
            base,
            run_a,
            a,
        }
    })
}

#[test]
fn training_logs_validates_keeps_checkpoints_and_plots() {
    let _serial = one_at_a_time();
    let Trained { base, run_a, a, .. } = trained();
    assert_eq!(
        a.log.iter().map(|l| l.step).collect::<Vec<_>>(),
        [2, 4, 6, 8, 10, 12]
    );
    assert!(a.log.iter().all(|l| l.loss.is_finite() && l.loss > 0.0));
    let validated: Vec<usize> = a
        .log
        .iter()
        .filter(|l| l.val_loss.is_some())
        .map(|l| l.step)
        .collect();
    assert_eq!(validated, [6, 12]);
    assert_eq!(
        names(&run_a.join("checkpoints")),
        ["best", "step-00000008", "step-00000012"],
        "keep = 2, and the best"
    );
    assert!(run_a.join("plots/loss.png").is_file());
    // The checkpoint of the lowest validation loss is kept apart from the newest ones.
    let best = a
        .log
        .iter()
        .filter_map(|l| l.val_loss.map(|v| (v, l.step)))
        .min_by(|x, y| x.0.total_cmp(&y.0))
        .map(|(_, step)| step);
    let kept = dualpose_train::checkpoint::read_state(&run_a.join("checkpoints/best")).unwrap();
    assert_eq!(Some(kept.step), best);
    let resolved = std::fs::read_to_string(run_a.join("config.toml")).unwrap();
    assert!(resolved.contains("max_steps = 12"));

    // The same run folder again without resume is refused.
    let err = run(base, run_a, TrainOptions::default()).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    assert!(
        matches!(err.root(), TrainError::WouldOverwrite { dir, .. } if dir == run_a),
        "{err:?}"
    );
}

#[test]
fn an_interrupted_run_resumes_to_the_same_losses() {
    let _serial = one_at_a_time();
    let Trained { dir, base, a, .. } = trained();
    // Interrupted at step 6, resumed to 12: the same losses.
    let run_b = dir.join("b");
    run(
        &config(dir, &["optim.max_steps=6"]),
        &run_b,
        TrainOptions::default(),
    )
    .unwrap();
    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::default()
    };
    let b = run(base, &run_b, resume).unwrap();
    assert_eq!(b.log.len(), a.log.len());
    for ((sa, la), (sb, lb)) in losses(a).into_iter().zip(losses(&b)) {
        assert_eq!(sa, sb);
        assert!(
            (la - lb).abs() <= 1e-6 * la.abs().max(1.0),
            "step {sa}: {la} vs {lb}"
        );
    }
}

#[test]
fn a_non_finite_loss_stops_training() {
    let _serial = one_at_a_time();
    let t = trained();
    nan_stops(&t.dir, &t.base);
}

#[test]
fn two_replicas_train_like_one_device() {
    let _serial = one_at_a_time();
    replicas_train_like_one_device(&trained().dir);
}

#[test]
fn a_locked_run_folder_is_refused() {
    let _serial = one_at_a_time();
    let t = trained();
    locked_run_folders_are_refused(&t.dir, &t.base);
}

#[test]
fn exported_weights_load_with_equal_outputs() {
    let _serial = one_at_a_time();
    let t = trained();
    exported_weights_match(&t.dir, &t.run_a);
    onnx_export_matches_its_sample(&t.dir, &t.run_a);
}

#[test]
fn a_nocs_split_is_evaluated_with_every_variant() {
    let _serial = one_at_a_time();
    let t = trained();
    nocs_evaluation(&t.dir, &t.base, &t.run_a);
}

#[test]
fn a_frame_is_inferred_with_an_overlay() {
    let _serial = one_at_a_time();
    let t = trained();
    frame_inference(&t.dir, &t.run_a);
}

#[test]
fn the_loss_terms_gradients_are_measured_at_a_checkpoint() {
    let _serial = one_at_a_time();
    let t = trained();
    term_gradients_of(&t.base, &t.run_a);
}

/// `dualpose gradients`: every term's loss and gradient norms, consistent with each other, under
/// Huber and under L2.
fn term_gradients_of(base: &Config, run_a: &Path) {
    use dualpose_train::term_gradients;
    let device = Device::flex();
    let report = term_gradients(base, run_a, 2, &device, &Quiet).expect("gradients");
    assert_eq!((report.step, report.batches), (12, 2));
    assert_eq!(report.loss, "huber (delta 1)");
    let names: Vec<&str> = report.terms.iter().map(|t| t.term.as_str()).collect();
    assert_eq!(
        names,
        ["quaternion", "translation", "size", "implicit", "total"]
    );
    let (parts, total) = report.terms.split_at(4);
    let total = &total[0];
    let sum: f64 = parts.iter().map(|t| t.loss).sum();
    assert!((total.loss - sum).abs() <= 1e-5 * sum, "{report}");
    for t in &report.terms {
        assert!(
            t.encoder_norm > 0.0 && t.encoder_norm.is_finite(),
            "{report}"
        );
        assert!(t.network_norm >= t.encoder_norm, "{report}");
    }
    // The total's gradient is the sum of the terms' (the triangle inequality, per batch).
    let bound: f64 = parts.iter().map(|t| t.encoder_norm).sum();
    assert!(total.encoder_norm <= bound * (1.0 + 1e-4), "{report}");
    assert!(
        report
            .residuals
            .iter()
            .all(|r| r.rms > 0.0 && r.median_norm > 0.0 && (0.0..=1.0).contains(&r.within_delta)),
        "{report}"
    );
    // A smaller delta puts fewer residuals inside it; under L2 the share is not defined.
    let mut small = base.clone();
    small.optim.huber_delta = 1e-3;
    let small = term_gradients(&small, run_a, 2, &device, &Quiet).expect("delta 1e-3");
    for (a, b) in report.residuals.iter().zip(&small.residuals) {
        assert!(b.within_delta <= a.within_delta, "{report}\n{small}");
        assert_eq!(a.rms, b.rms, "the same checkpoint and batches");
    }
    let mut l2 = base.clone();
    l2.optim.loss = dualpose_model::loss::LossKind::L2;
    let l2 = term_gradients(&l2, run_a, 2, &device, &Quiet).expect("l2");
    assert_eq!(l2.loss, "l2");
    assert!(l2.residuals.iter().all(|r| r.within_delta.is_nan()));
    // Under L2 every instance pulls alike: the top tenth (of 2 batches of 4, the largest one)
    // holds an eighth; under Huber the hardest instance holds more.
    assert!(
        l2.residuals
            .iter()
            .all(|r| (r.top_tenth_share - 1.0 / 8.0).abs() < 1e-9),
        "{l2}"
    );
    assert!(
        report
            .residuals
            .iter()
            .all(|r| r.top_tenth_share > 1.0 / 8.0),
        "{report}"
    );
    assert!(
        l2.terms[0].loss > report.terms[0].loss,
        "|e| above e^2 / 2 for |e| < 2"
    );
    let err = term_gradients(base, run_a, 0, &device, &Quiet)
        .expect_err("no batch")
        .to_string();
    assert!(err.contains("--batches"), "{err}");
}

/// A NaN stops training, keeps the last good checkpoint and says which (or that none exists).
fn nan_stops(dir: &Path, base: &Config) {
    let run_c = dir.join("c");
    let nan_at = |step| TrainOptions {
        inject_nan_at: Some(step),
        ..TrainOptions::default()
    };
    let err = run(base, &run_c, nan_at(6)).unwrap_err();
    assert!(
        matches!(err.root(), TrainError::NonFinite { step: 6, last_good: Some(good), .. }
            if good.ends_with("step-00000004")),
        "{err:?}"
    );
    let err = err.to_string();
    assert!(
        err.contains("at step 6 (batch of cache records ")
            && err.contains("The last good checkpoint is")
            && err.contains("step-00000004"),
        "{err}"
    );
    assert!(!run_c.join("checkpoints/step-00000006").exists());
    let err = run(base, &dir.join("c2"), nan_at(2)).unwrap_err();
    assert!(
        matches!(
            err.root(),
            TrainError::NonFinite {
                step: 2,
                last_good: None,
                ..
            }
        ),
        "{err:?}"
    );
    let err = err.to_string();
    assert!(err.contains("No checkpoint was written yet"), "{err}");
    assert!(!err.contains("is none"), "{err}");
}

/// Two replicas on one device (`--devices 0,0`) at global batch 4 give the losses of one device
/// at batch 4, and their checkpoint resumes on one device.
fn replicas_train_like_one_device(dir: &Path) {
    let short = config(
        dir,
        &["optim.max_steps=5", "log.every=1", "checkpoint.every=3"],
    );
    let flex = Device::flex();
    let one = train(
        &short,
        &dir.join("one"),
        std::slice::from_ref(&flex),
        TrainOptions::default(),
        &Quiet,
    )
    .unwrap();
    let pair = [flex.clone(), flex.clone()];
    let two = train(
        &short,
        &dir.join("two"),
        &pair,
        TrainOptions::default(),
        &Quiet,
    )
    .unwrap();
    assert_eq!(one.log.len(), 5);
    assert_close(&losses(&one), &losses(&two), 1e-4);
    // Three replicas cannot split a batch of 4.
    let three = [flex.clone(), flex.clone(), flex.clone()];
    let err = train(
        &short,
        &dir.join("three"),
        &three,
        TrainOptions::default(),
        &Quiet,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("does not split evenly over 3 devices"),
        "{err}"
    );
    // The 2-replica checkpoint of step 3 resumes on one device to the same losses.
    std::fs::remove_dir_all(dir.join("two/checkpoints/step-00000005")).unwrap();
    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::default()
    };
    let resumed = train(&short, &dir.join("two"), &[flex], resume, &Quiet).unwrap();
    assert_close(&losses(&one), &losses(&resumed), 1e-4);
}

/// Equal steps and losses within `relative`.
fn assert_close(a: &[(usize, f64)], b: &[(usize, f64)], relative: f64) {
    assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
    for ((sa, la), (sb, lb)) in a.iter().zip(b) {
        assert_eq!(sa, sb);
        assert!(
            (la - lb).abs() <= relative * la.abs().max(1e-3),
            "step {sa}: {la} vs {lb}"
        );
    }
}

/// A second trainer on a folder another one holds is refused, naming the folder and process.
fn locked_run_folders_are_refused(dir: &Path, base: &Config) {
    let run_d = dir.join("d");
    let held = dualpose_io::FolderLock::acquire(&run_d).unwrap();
    let err = run(base, &run_d, TrainOptions::default()).unwrap_err();
    assert!(
        matches!(err.root(), TrainError::RunFolderInUse { dir, pid: Some(pid), .. }
            if dir == &run_d && *pid == std::process::id()),
        "{err:?}"
    );
    let err = err.to_string();
    assert!(
        err.contains(&run_d.display().to_string())
            && err.contains(&format!("process {}", std::process::id())),
        "{err}"
    );
    assert!(!run_d.join("log.jsonl").exists(), "nothing written");
    drop(held);
}

/// Exported weights load into a fresh network with equal outputs.
fn exported_weights_match(dir: &Path, run_a: &Path) {
    let device = Device::flex();
    let out = dir.join("m.safetensors");
    export(run_a, &out, &device).unwrap();
    assert!(dir.join("m.safetensors.json").is_file());
    let index = safetensors_index(&out).unwrap();
    for prefix in ["encoder.", "explicit.", "implicit."] {
        assert!(index.iter().any(|t| t.name.starts_with(prefix)), "{prefix}");
    }
    let (model, state) = dualpose_train::checkpoint::load_model(
        &dualpose_train::checkpoint::resolve(run_a).unwrap(),
        &device,
    )
    .unwrap();
    let total: usize = index
        .iter()
        .map(|t| t.shape.iter().product::<usize>())
        .sum();
    assert_eq!(total, model.num_params());
    device.seed(2);
    let mut fresh = state.model.init(&device).unwrap();
    fresh
        .load_from(&mut SafetensorsStore::from_file(out.clone()))
        .unwrap();
    let (n, p) = (state.model.grid, state.model.n_points);
    let uniform = |lo, hi| burn::tensor::Distribution::Uniform(lo, hi);
    let input = PoseInput::from_batch_major(
        Tensor::random([2, n, n, 1], uniform(0.0, 0.2), &device),
        Tensor::random([2, n, n, 3], uniform(-0.5, 0.5), &device),
        Tensor::random([2, p, 3], uniform(-0.1, 0.1), &device),
    );
    let quaternion = |m: &dualpose_model::DualPoseNet| {
        m.forward(input.clone())
            .quaternion
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    assert_eq!(quaternion(&model), quaternion(&fresh));
    assert!(safetensors_index(&dir.join("m.safetensors.json")).is_err());
}

/// The ONNX export of the checkpoint: wired, with the checkpoint's checksum in its metadata, and
/// a sample whose tensors are the graph's inputs and outputs with their fixed sizes.
fn onnx_export_matches_its_sample(dir: &Path, run_a: &Path) {
    use dualpose_train::export::{OnnxSample, OnnxSource, export_onnx};
    let (model, sample) = (dir.join("m.onnx"), dir.join("m.sample.safetensors"));
    let request = OnnxSample {
        path: &sample,
        batch: 3,
        seed: 1,
    };
    let summary = export_onnx(
        OnnxSource::Checkpoint(run_a),
        &model,
        Some(request),
        &Device::flex(),
    )
    .expect("exports");
    let checkpoint = dualpose_train::checkpoint::resolve(run_a).unwrap();
    let state = dualpose_train::checkpoint::read_state(&checkpoint).unwrap();
    let meta: std::collections::HashMap<_, _> = summary.metadata.iter().cloned().collect();
    assert_eq!(meta["kind"], "dualposenet");
    assert_eq!(
        meta["checkpoint_checksum"],
        format!("xxh3:{}", state.checksums["model.bpk"])
    );
    let proto = dualpose_onnx::from_bytes(&std::fs::read(&model).unwrap()).unwrap();
    dualpose_onnx::check_wiring(&proto).unwrap();
    let bytes = std::fs::read(&sample).unwrap();
    let tensors = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let graph = proto.graph.as_ref().unwrap();
    for (prefix, values) in [("input/", &graph.input), ("output/", &graph.output)] {
        for value in values.iter() {
            let view = tensors.tensor(&format!("{prefix}{}", value.name)).unwrap();
            let dims = &value.type_.tensor_type().shape.dim;
            assert_eq!(view.shape().len(), dims.len(), "{}", value.name);
            for (size, dim) in view.shape().iter().zip(dims) {
                if dim.has_dim_value() {
                    assert_eq!(*size as i64, dim.dim_value(), "{}", value.name);
                } else if dim.dim_param() == "batch" {
                    assert_eq!(*size, 3, "{}", value.name);
                }
            }
        }
    }
    assert_eq!(tensors.len(), graph.input.len() + graph.output.len());
}

fn request(out: PathBuf) -> EvalRequest {
    EvalRequest {
        limit: Some(3),
        out: Some(out),
        ..EvalRequest::default()
    }
}

/// Every variant and the baseline, one results pickle per image, reports; a rerun skips
/// finished images; ground-truth masks equal the generator's detections.
fn nocs_evaluation(dir: &Path, base: &Config, run_a: &Path) {
    let device = Device::flex();
    let config = config(dir, &["refine.max_iters=2"]);
    let all = EvalRequest {
        refine: true,
        variants: true,
        baseline: Some(Baseline::Pca),
        ..request(dir.join("eval"))
    };
    let summary = evaluate(&config, run_a, &device, &all, &Quiet).unwrap();
    for variant in ["explicit", "implicit", "refined", "pca"] {
        let results = dir.join("eval").join(variant).join("results");
        assert_eq!(names(&results).len(), 3, "{variant}");
        let json = std::fs::read_to_string(dir.join("eval").join(variant).join("report.json"));
        assert!(json.unwrap().contains("iou50"), "{variant}");
    }
    assert!(
        summary.summary.contains("| pca |") && summary.summary.contains("refinement:"),
        "{}",
        summary.summary
    );
    // The legacy and the fixed 3D IoU side by side; the configured one is the headline.
    assert!(
        summary
            .summary
            .contains("IoU50 legacy | IoU75 legacy | IoU25 fixed")
    );
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval/summary.json")).unwrap())
            .unwrap();
    for row in &rows {
        assert_eq!(row["iou_mode"], "legacy");
        assert_eq!(row["iou50"], row["legacy_iou50"]);
        assert!(row["fixed_iou50"].is_number() && row["fixed_iou75"].is_number());
    }
    // A rerun finds every image done: the result files are not rewritten.
    let before = std::fs::metadata(dir.join("eval/explicit/results"))
        .and_then(|_| std::fs::read(first_pickle(&dir.join("eval/explicit/results"))))
        .unwrap();
    evaluate(&config, run_a, &device, &all, &Quiet).unwrap();
    let after = std::fs::read(first_pickle(&dir.join("eval/explicit/results"))).unwrap();
    assert_eq!(before, after);

    // The generator's detections are the ground-truth masks: --gt-masks gives the same results.
    let gt = EvalRequest {
        gt_masks: true,
        iterative: false,
        ..request(dir.join("eval-gt"))
    };
    evaluate(base, run_a, &device, &gt, &Quiet).unwrap();
    let (x, y) = (
        dir.join("eval/explicit/results"),
        dir.join("eval-gt/explicit/results"),
    );
    for name in names(&x) {
        assert_eq!(
            std::fs::read(x.join(&name)).unwrap(),
            std::fs::read(y.join(&name)).unwrap(),
            "{name}"
        );
    }
    // The default output folder is inside the run folder.
    let default = EvalRequest {
        out: None,
        limit: Some(1),
        ..request(PathBuf::new())
    };
    let summary = evaluate(base, run_a, &device, &default, &Quiet).unwrap();
    assert_eq!(summary.out, run_a.join("eval/test"));
    // A ground-truth mask of another size than its frame is an error naming the mask.
    let mask = first_test_frame(dir).join("0000_mask.png");
    let original = std::fs::read(&mask).unwrap();
    write_png_u8(&mask, 4, 4, 1, &[1; 16]).unwrap();
    let overwrite = EvalRequest {
        overwrite: true,
        ..gt.clone()
    };
    let err = evaluate(base, run_a, &device, &overwrite, &Quiet)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("0000_mask.png") && err.contains("4x4"),
        "{err}"
    );
    // Under `data.on_error = "skip"` the frame is listed and its ground truth scored as misses;
    // once it reads again, a rerun evaluates it (without --overwrite) and drops the list.
    let skipping = crate::config(dir, &["data.on_error=skip", "data.max_skipped=1"]);
    let summary = evaluate(&skipping, run_a, &device, &overwrite, &Quiet).unwrap();
    assert!(
        summary.summary.contains("1 frames could not be read")
            && summary
                .summary
                .contains("1 scored with their ground-truth objects as misses"),
        "{}",
        summary.summary
    );
    let listed = std::fs::read_to_string(dir.join("eval-gt/unreadable.json")).unwrap();
    assert!(
        listed.contains("0000_mask.png") && listed.contains("\"scored_as_misses\": true"),
        "{listed}"
    );
    let results = dualpose_eval::results::read_results_file(&first_pickle(&y)).unwrap();
    assert!(results[0].predictions.is_empty() && !results[0].gt.is_empty());
    std::fs::write(&mask, &original).unwrap();
    evaluate(&skipping, run_a, &device, &gt, &Quiet).unwrap();
    assert!(!dir.join("eval-gt/unreadable.json").exists());
    let results = dualpose_eval::results::read_results_file(&first_pickle(&y)).unwrap();
    assert!(!results[0].predictions.is_empty());
}

fn first_pickle(dir: &Path) -> PathBuf {
    dir.join(&names(dir)[0])
}

fn first_test_frame(dir: &Path) -> PathBuf {
    dir.join("data/Real/test/scene_1")
}

/// Inference on one frame: poses and boxes, an overlay; mismatched inputs are errors.
fn frame_inference(dir: &Path, run_a: &Path) {
    let device = Device::flex();
    let checkpoint = dualpose_train::checkpoint::resolve(run_a).unwrap();
    let (predictor, _) = Predictor::load(
        &checkpoint,
        &device,
        InferConfig::default(),
        Some(RefineConfig {
            max_iters: 2,
            ..RefineConfig::default()
        }),
    )
    .unwrap();
    let prefix = first_test_frame(dir).join("0001");
    let file = |s: &str| PathBuf::from(format!("{}{s}", prefix.display()));
    let color = dualpose_data::nocs::read_color(&file("_color.png")).unwrap();
    let depth = dualpose_data::nocs::read_depth(&file("_depth.png"), true).unwrap();
    let mask_path = file("_mask.png");
    let mask = dualpose_data::nocs::read_mask(&mask_path).unwrap();
    let frame = FrameInput {
        color: &color,
        depth: &depth,
        mask: &mask,
        depth_path: &file("_depth.png"),
        mask_path: &mask_path,
        classes: dualpose_train::infer::classes_of_meta(&file("_meta.txt")).unwrap(),
        class_names: &dualpose_geometry::datasets::Dataset::Nocs.labels(),
        intrinsics: dualpose_data::nocs::Style::Real.intrinsics(),
    };
    let inference = infer_frame(&frame, &predictor, &Quiet).unwrap();
    assert!(!inference.objects.is_empty());
    let first = &inference.objects[0];
    assert!(first.class.is_some() && first.refinement.is_some());
    let diagonal = first.size.iter().map(|s| s * s).sum::<f64>().sqrt();
    assert!((diagonal - first.scale).abs() < 1e-9);
    let overlay = dir.join("overlay.png");
    inference.overlay.save_png(&overlay).unwrap();
    assert!(overlay.is_file());
    let small = dualpose_data::nocs::InstanceMask {
        width: 4,
        height: 4,
        ids: vec![1; 16],
    };
    let err = infer_frame(
        &FrameInput {
            mask: &small,
            classes: Vec::new(),
            ..frame
        },
        &predictor,
        &Quiet,
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(
        err.contains("_mask.png") && err.contains("colour image"),
        "{err}"
    );
}

fn fixtures(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn untrained_predictor() -> Predictor {
    let device = Device::flex();
    let config = DualPoseNetConfig::small();
    device.seed(0);
    Predictor {
        model: config.init(&device).unwrap(),
        config,
        device,
        infer: InferConfig::default(),
        refiner: None,
        implicit: false,
        max_batch: dualpose_train::predict::DEFAULT_MAX_BATCH,
        second: None,
        vinet: None,
    }
}

fn inside(i: usize) -> bool {
    (8..40).contains(&(i / 48)) && (8..40).contains(&(i % 48))
}

fn read_report(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("explicit/report.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// A 48 x 48 YCB keyframe with object 1 visible and object 5 listed but not visible.
fn ycb_split(dir: &Path) -> YcbTest {
    let ycb = dir.join("ycb");
    let prefix = ycb.join("data/0048/000001");
    std::fs::create_dir_all(prefix.parent().unwrap()).unwrap();
    let [c, d, l, m] = dualpose_data::ycb::frame_paths(&prefix);
    write_png_u8(&c, 48, 48, 3, &[90; 48 * 48 * 3]).unwrap();
    let depth: Vec<u16> = (0..48 * 48)
        .map(|i| if inside(i) { 8000 + (i % 7) as u16 } else { 0 })
        .collect();
    write_png_u16(&d, 48, 48, &depth).unwrap();
    let labels: Vec<u8> = (0..48 * 48).map(|i| u8::from(inside(i))).collect();
    write_png_u8(&l, 48, 48, 1, &labels).unwrap();
    std::fs::copy(fixtures("ycb").join("meta_compressed.mat"), &m).unwrap();
    std::fs::write(ycb.join("classes.txt"), "can\nb\nc\nd\ne\n").unwrap();
    std::fs::write(ycb.join("keyframes.txt"), "0048/000001\n").unwrap();
    for name in ["can", "e"] {
        let folder = ycb.join("models").join(name);
        std::fs::create_dir_all(&folder).unwrap();
        std::fs::write(
            folder.join("points.xyz"),
            "0 0 0\n0.05 0.02 0.01\n-0.03 0.04 0.02\n",
        )
        .unwrap();
    }
    YcbTest {
        root: ycb,
        list: "keyframes.txt".into(),
        classes: "classes.txt".into(),
        models: "models".into(),
        posecnn: PathBuf::new(),
    }
}

/// LineMOD object 1, frame 0.
fn linemod_split(dir: &Path) -> LinemodTest {
    let lm = dir.join("linemod");
    let obj = dualpose_data::linemod::object_dir(&lm, 1);
    for sub in ["rgb", "depth", "mask"] {
        std::fs::create_dir_all(obj.join(sub)).unwrap();
    }
    std::fs::copy(fixtures("linemod").join("gt.yml"), obj.join("gt.yml")).unwrap();
    std::fs::write(obj.join("test.txt"), "0000\n").unwrap();
    std::fs::create_dir_all(lm.join("models")).unwrap();
    for file in ["obj_01.ply", "models_info.yml"] {
        std::fs::copy(fixtures("linemod").join(file), lm.join("models").join(file)).unwrap();
    }
    write_png_u8(&obj.join("rgb/0000.png"), 48, 48, 3, &[60; 48 * 48 * 3]).unwrap();
    write_png_u16(&obj.join("depth/0000.png"), 48, 48, &[1000; 48 * 48]).unwrap();
    let mask: Vec<u8> = (0..48 * 48)
        .flat_map(|i| if inside(i) { [255; 3] } else { [0; 3] })
        .collect();
    write_png_u8(&obj.join("mask/0000.png"), 48, 48, 3, &mask).unwrap();
    LinemodTest {
        root: lm,
        list: LinemodSplit::Test,
        objects: vec![1],
        segnet: false,
    }
}

/// The explicit pose of every frame, stopping at the first unreadable one.
fn explicit_only(predictor: &Predictor) -> InstanceEval<'_> {
    InstanceEval {
        predictor,
        variants: &[Variant::Explicit],
        limit: None,
        seed: 0,
        policy: Default::default(),
    }
}

#[test]
fn ycb_and_linemod_splits_give_reports() {
    let _serial = one_at_a_time();
    single_threaded();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let predictor = untrained_predictor();
    let ycb = ycb_split(dir);
    let out = dir.join("ycb-out");
    std::fs::create_dir_all(&out).unwrap();
    explicit_only(&predictor)
        .evaluate(&TestSection::Ycb(ycb.clone()), &out, &Quiet)
        .unwrap();
    let report = read_report(&out);
    assert_eq!(report["can"]["instances"], 1);
    assert_eq!(report["can"]["failed"], 0);
    // Object 5 is listed but not visible: a failure (infinite distance, AUC 0), not a skip; the
    // mean is over the classes.
    assert_eq!(report["e"]["failed"], 1);
    assert_eq!(report["e"]["adds_auc"], 0.0);
    let auc = |r: &serde_json::Value, c: &str| r[c]["adds_auc"].as_f64().unwrap();
    assert!((auc(&report, "mean") - auc(&report, "can") / 2.0).abs() < 1e-9);
    assert_eq!(report["mean"]["instances"], 2);

    // The same keyframe with PoseCNN's segmentation: class 1 is segmented as in the labels
    // (the same prediction), class 5 is not detected (a miss).
    let posecnn = ycb.root.join("results_PoseCNN_RSS2018");
    std::fs::create_dir_all(&posecnn).unwrap();
    std::fs::copy(
        fixtures("ycb").join("posecnn_000000.mat"),
        posecnn.join("000000.mat"),
    )
    .unwrap();
    let with_posecnn = TestSection::Ycb(YcbTest {
        posecnn: "results_PoseCNN_RSS2018".into(),
        ..ycb.clone()
    });
    let out2 = dir.join("ycb-posecnn");
    std::fs::create_dir_all(&out2).unwrap();
    explicit_only(&predictor)
        .evaluate(&with_posecnn, &out2, &Quiet)
        .unwrap();
    let again = read_report(&out2);
    assert!((auc(&again, "can") - auc(&report, "can")).abs() < 1e-6);
    assert_eq!(again["e"]["failed"], 1);
    // A keyframe without its results file is an error naming the file.
    std::fs::remove_file(posecnn.join("000000.mat")).unwrap();
    let err = explicit_only(&predictor)
        .evaluate(&with_posecnn, &out2, &Quiet)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("000000.mat"), "{err}");
    // Skipping it instead scores the keyframe's objects as misses and lists it.
    let skipping = InstanceEval {
        policy: dualpose_data::check::FramePolicy {
            on_error: dualpose_data::check::OnError::Skip,
            max_skipped: dualpose_data::check::SkipLimit::Count(1),
        },
        ..explicit_only(&predictor)
    };
    let summary = skipping.evaluate(&with_posecnn, &out2, &Quiet).unwrap();
    assert!(
        summary.summary.contains("1 frames could not be read"),
        "{}",
        summary.summary
    );
    let missed = read_report(&out2);
    assert_eq!(
        (
            missed["can"]["failed"].as_u64(),
            missed["e"]["failed"].as_u64()
        ),
        (Some(1), Some(1))
    );
    let listed = std::fs::read_to_string(out2.join("unreadable.json")).unwrap();
    assert!(
        listed.contains("000000.mat") && listed.contains("\"scored_as_misses\": true"),
        "{listed}"
    );

    let lm = linemod_split(dir);
    let out3 = dir.join("lm-out");
    std::fs::create_dir_all(&out3).unwrap();
    explicit_only(&predictor)
        .evaluate(&TestSection::Linemod(lm.clone()), &out3, &Quiet)
        .unwrap();
    let report = read_report(&out3);
    assert_eq!(report["01"]["instances"], 1);
    // An untrained network does not pass the 10 % rule.
    assert_eq!(report["01"]["accuracy"], 0.0);
    // An object without a models_info.yml entry is an error naming the object and the file.
    let info = lm.root.join("models/models_info.yml");
    let text = std::fs::read_to_string(&info).unwrap();
    let without_1: String = text
        .split("\n2:")
        .nth(1)
        .map(|rest| format!("2:{rest}"))
        .unwrap_or_default();
    std::fs::write(&info, without_1).unwrap();
    let err = explicit_only(&predictor)
        .evaluate(&TestSection::Linemod(lm), &out3, &Quiet)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("models_info.yml") && err.contains("object 1"),
        "{err}"
    );
}

#[test]
fn options_of_nocs_splits_are_refused_on_instance_splits() {
    let _serial = one_at_a_time();
    let base = request(PathBuf::from("out"));
    for (request, flag) in [
        (
            EvalRequest {
                variants: true,
                ..base.clone()
            },
            "--variants",
        ),
        (
            EvalRequest {
                baseline: Some(Baseline::Pca),
                ..base.clone()
            },
            "--baseline",
        ),
        (
            EvalRequest {
                gt_masks: true,
                iterative: false,
                ..base.clone()
            },
            "--gt-masks",
        ),
        (
            EvalRequest {
                overwrite: true,
                ..base.clone()
            },
            "--overwrite",
        ),
    ] {
        let err = refuse_nocs_options(&request).unwrap_err().to_string();
        assert!(err.contains(flag) && err.contains("NOCS"), "{err}");
    }
    refuse_nocs_options(&EvalRequest {
        refine: true,
        ..base
    })
    .unwrap();
}

/// On wgpu (lavapipe in CI): the first losses equal flex's (one seed, one network: the weights
/// are drawn on the host), training uses the device Adam, a checkpoint resumes on the other
/// backend with the losses of an uninterrupted run, and two replicas on one wgpu device train
/// like one.
#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn training_on_wgpu_matches_flex_and_resumes_across_backends() {
    let _serial = one_at_a_time();
    single_threaded();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let short = config(
        dir,
        &[
            "optim.max_steps=4",
            "log.every=1",
            "checkpoint.every=2",
            "eval.every=0",
        ],
    );
    let flex = Device::flex();
    let wgpu = Device::wgpu(burn::tensor::DeviceKind::Cpu);
    let fresh = TrainOptions::default();
    let on_flex = train(
        &short,
        &dir.join("flex"),
        std::slice::from_ref(&flex),
        fresh,
        &Quiet,
    )
    .unwrap();
    let on_wgpu = train(
        &short,
        &dir.join("wgpu"),
        std::slice::from_ref(&wgpu),
        fresh,
        &Quiet,
    )
    .unwrap();
    assert_close(&losses(&on_flex), &losses(&on_wgpu), 1e-3);

    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::default()
    };
    for (written_on, resumed_on) in [("wgpu", flex.clone()), ("flex", wgpu.clone())] {
        let run_dir = dir.join(written_on);
        std::fs::remove_dir_all(run_dir.join("checkpoints/step-00000004")).unwrap();
        let resumed = train(&short, &run_dir, &[resumed_on], resume, &Quiet).unwrap();
        assert_close(&losses(&on_flex), &losses(&resumed), 1e-3);
    }

    let pair = [wgpu.clone(), wgpu];
    let two = train(&short, &dir.join("pair"), &pair, fresh, &Quiet).unwrap();
    assert_close(&losses(&on_flex), &losses(&two), 1e-3);
}
