//! `dualpose eval`: a checkpoint on a NOCS-format test split: detections, the instance pipeline,
//! the 3-pass inference (and refinement), one NOCS results pickle per image and variant, and the
//! metrics report.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use dualpose_data::instance::masked_pixels;
use dualpose_data::nocs::{FramePaths, read_color, read_depth, read_detections};
use dualpose_eval::nocs::{EvalOptions, NocsEvaluator};
use dualpose_eval::report::{Report, write_curves_png};
use dualpose_eval::results::{FrameResult, PredictedObject, load_results_dir, write_results_file};
use dualpose_geometry::iou::IouMode;
use dualpose_geometry::nalgebra::{Matrix3, SymmetricEigen, Vector3};
use dualpose_geometry::similarity::Similarity;
use dualpose_model::infer::{InferConfig, pose_from_implicit, predict_instance, refine_prediction};
use dualpose_model::loss::LossKind;
use dualpose_model::refine::RefineConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::backend::device_for;
use crate::checkpoint;
use crate::config::ConfigArgs;
use crate::progress::Progress;

/// Options of `dualpose eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The configuration and its overrides.
    #[command(flatten)]
    config: ConfigArgs,
    /// A checkpoint folder, its `model.bpk`, or a run folder (its newest checkpoint).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Refine each instance (the paper's refined learning of pose consistency).
    #[arg(long)]
    refine: bool,
    /// Report every variant side by side: explicit, implicit (Umeyama), and refined with
    /// `--refine`.
    #[arg(long)]
    variants: bool,
    /// Also evaluate a non-learned baseline: `pca` (centroid, PCA axes, extents along them).
    #[arg(long)]
    baseline: Option<String>,
    /// Output folder (default: `<run>/eval/test`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Recompute images whose result files exist.
    #[arg(long)]
    overwrite: bool,
    /// Use the frames' ground-truth instance masks (`*_mask.png` with the classes of
    /// `*_meta.txt`, score 1) instead of the detections of the pickles.
    #[arg(long)]
    gt_masks: bool,
    /// Evaluate only the first N images.
    #[arg(long)]
    images: Option<usize>,
    /// Backend.
    #[arg(long, default_value = "flex")]
    backend: String,
}

/// The estimate of one detection for every variant.
struct Estimates {
    explicit: Option<(Similarity, [f64; 3])>,
    implicit: Option<(Similarity, [f64; 3])>,
    refined: Option<(Similarity, [f64; 3])>,
    pca: Option<(Similarity, [f64; 3])>,
    refine_seconds: f64,
    refine_steps: usize,
}

/// The non-learned baseline: translation = box centre along the PCA axes of the points (OpenCV
/// frame), rotation = the PCA axes (largest variance as y, the object up axis of most classes),
/// size = the extents along them.
pub fn pca_pose(points: &[Vector3<f64>]) -> Option<(Similarity, [f64; 3])> {
    if points.len() < 4 {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    // Columns x, y, z = second, first and third principal axes.
    let y = eig.eigenvectors.column(order[0]).into_owned();
    let x = eig.eigenvectors.column(order[1]).into_owned();
    let z = x.cross(&y);
    let rotation = Matrix3::from_columns(&[x, y, z]);
    let local: Vec<Vector3<f64>> = points
        .iter()
        .map(|p| rotation.transpose() * (p - mean))
        .collect();
    let (lo, hi) = local.iter().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(p), hi.sup(p)),
    );
    let extents = hi - lo;
    let diagonal = extents.norm();
    if !(diagonal > 0.0 && diagonal.is_finite()) {
        return None;
    }
    let centre = mean + rotation * ((lo + hi) / 2.0);
    let scales = [
        extents.x / diagonal,
        extents.y / diagonal,
        extents.z / diagonal,
    ];
    Some((
        Similarity {
            scale: diagonal,
            rotation,
            translation: centre,
        },
        scales,
    ))
}

/// The frame prefix of an `image_path` (`data/CAMERA/val/00000/0000`) under `root`: without the
/// leading `data/`, matching the first folder case-insensitively (DualPoseNet writes `camera/`).
fn frame_prefix(root: &Path, image_path: &str) -> Option<PathBuf> {
    let relative = image_path.strip_prefix("data/").unwrap_or(image_path);
    let direct = root.join(relative);
    if FramePaths::new(&direct).color.is_file() {
        return Some(direct);
    }
    let (first, rest) = relative.split_once('/')?;
    let entries = std::fs::read_dir(root).ok()?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.eq_ignore_ascii_case(first) {
            let candidate = root.join(name).join(rest);
            if FramePaths::new(&candidate).color.is_file() {
                return Some(candidate);
            }
        }
    }
    None
}

#[derive(Serialize)]
struct VariantSummary {
    variant: String,
    iou25: f64,
    iou50: f64,
    iou75: f64,
    deg5_cm2: f64,
    deg5_cm5: f64,
    deg10_cm2: f64,
    deg10_cm5: f64,
    combined_iou50_10deg_20pct: f64,
}

/// Runs `dualpose eval`.
pub fn run(args: EvalArgs) -> Result<()> {
    let config = args.config.load()?;
    let Some(test) = &config.data.test else {
        bail!(
            "{}: no [data.test] section (root, style, detections)",
            args.config.config.display()
        );
    };
    if let Some(b) = &args.baseline
        && b != "pca"
    {
        bail!("--baseline {b}: the available baseline is pca");
    }
    let dir = checkpoint::resolve(&args.checkpoint)?;
    let out = args.out.clone().unwrap_or_else(|| {
        dir.parent().and_then(Path::parent).map_or_else(
            || PathBuf::from("eval"),
            |run| run.join("eval").join("test"),
        )
    });
    let base = device_for(&args.backend)?;
    let (model, state) = checkpoint::load_model(&dir, &base)?;
    let model_config = state.model.clone();
    let refine_model = checkpoint::load_for_refinement(&dir, &base, args.refine)?;
    let infer = InferConfig {
        passes: config.infer.passes,
        filter_radius: config.infer.filter_radius,
        min_points: config.infer.min_points,
    };
    let refine = RefineConfig {
        lr: config.refine.lr,
        epsilon: config.refine.epsilon,
        max_iters: config.refine.max_iters,
        loss: if config.optim.loss == "l2" {
            LossKind::L2
        } else {
            LossKind::Huber
        },
    };
    if test.kind != "nocs" {
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
        let setup = crate::evaluate_instance::Setup {
            model: &model,
            model_config: &model_config,
            device: &base,
            refine_model: refine_model.as_ref(),
            infer,
            refine,
            limit: args.images,
            out: &out,
        };
        return crate::evaluate_instance::run(test, &setup);
    }
    let mut variants: Vec<&str> = Vec::new();
    if args.variants || !args.refine {
        variants.push("explicit");
    }
    if args.variants && model_config.implicit {
        variants.push("implicit");
    }
    if args.refine {
        variants.push("refined");
    }
    if args.baseline.is_some() {
        variants.push("pca");
    }
    let detections_dir = test.root.join(&test.detections);
    let mut files: Vec<PathBuf> = dualpose_eval::results::result_files(&detections_dir)
        .with_context(|| format!("listing the detections in {}", detections_dir.display()))?;
    if files.is_empty() {
        bail!(
            "no detection pickles (*.pkl) under {}",
            detections_dir.display()
        );
    }
    if let Some(n) = args.images {
        files.truncate(n);
    }
    for v in &variants {
        std::fs::create_dir_all(out.join(v).join("results"))
            .with_context(|| format!("creating {}", out.join(v).display()))?;
    }
    let intrinsics = test.style.intrinsics();
    let progress = Progress::new("eval", "images");
    let start = Instant::now();
    let (mut refine_seconds, mut refine_steps, mut refined_instances) = (0.0, 0usize, 0usize);
    for (index, file) in files.iter().enumerate() {
        let name = file
            .file_name()
            .map(|n| n.to_os_string())
            .unwrap_or_default();
        let targets: Vec<PathBuf> = variants
            .iter()
            .map(|v| out.join(v).join("results").join(&name))
            .collect();
        if !args.overwrite && targets.iter().all(|t| t.is_file()) {
            progress.update(index + 1, files.len(), ", already done");
            continue;
        }
        let detections = read_detections(file)?;
        let (image_path, gt) = FrameResult::ground_truth(&detections.dict)
            .map_err(|m| anyhow::anyhow!("{}: {m}", file.display()))?;
        let path_text = detections.image_path.clone().unwrap_or(image_path.clone());
        let prefix = frame_prefix(&test.root, &path_text).with_context(|| {
            format!(
                "{}: image_path `{path_text}` not found under {}",
                file.display(),
                test.root.display()
            )
        })?;
        let paths = FramePaths::new(&prefix);
        let color = read_color(&paths.color)?;
        let depth = read_depth(&paths.depth, true)?;
        if (color.width as usize, color.height as usize) != (detections.width, detections.height)
            || (depth.width, depth.height) != (color.width, color.height)
        {
            bail!(
                "{}: masks are {}x{} but {} is {}x{} and its depth {}x{}",
                file.display(),
                detections.width,
                detections.height,
                paths.color.display(),
                color.width,
                color.height,
                depth.width,
                depth.height
            );
        }
        let mut rng = ChaCha8Rng::seed_from_u64(config.optim.seed ^ index as u64);
        let mut per_variant: Vec<Vec<PredictedObject>> = vec![Vec::new(); variants.len()];
        let gt_detections;
        let used = if args.gt_masks {
            gt_detections = ground_truth_detections(&paths)?;
            &gt_detections
        } else {
            &detections.detections
        };
        for det in used {
            let pixels = masked_pixels(&color, &depth, |i| det.mask[i], None, &intrinsics);
            let (flipped, colours) = pixels.network_points();
            let mut estimates = Estimates {
                explicit: None,
                implicit: None,
                refined: None,
                pca: None,
                refine_seconds: 0.0,
                refine_steps: 0,
            };
            let prediction = predict_instance(
                &model,
                &model_config,
                &flipped,
                &colours,
                &infer,
                &mut rng,
                &base,
            )?;
            if prediction.passes > 0 {
                estimates.explicit = Some((prediction.pose, prediction.scales));
                if variants.contains(&"implicit")
                    && let Some(prepared) = &prediction.prepared
                {
                    let out = model.forward(prepared.input.clone());
                    if let Some(canonical) = out.canonical {
                        let q = canonical
                            .into_data()
                            .try_to_vec::<f32>()
                            .unwrap_or_default();
                        let p = prepared
                            .input
                            .points
                            .clone()
                            .into_data()
                            .try_to_vec::<f32>()
                            .unwrap_or_default();
                        let chunk = |v: &[f32]| {
                            v.chunks_exact(3)
                                .map(|c| [c[0], c[1], c[2]])
                                .collect::<Vec<_>>()
                        };
                        estimates.implicit =
                            pose_from_implicit(&chunk(&q), &chunk(&p), prepared.centroid)
                                .map(|pose| (pose, prediction.scales));
                    }
                }
                if let Some((ad_model, ad)) = &refine_model {
                    let mut refined = prediction.clone();
                    let t = Instant::now();
                    refine_prediction(ad_model, &mut refined, &refine, ad)?;
                    estimates.refine_seconds = t.elapsed().as_secs_f64();
                    estimates.refine_steps = refined.refinement.map_or(0, |r| r.2);
                    estimates.refined = Some((refined.pose, refined.scales));
                }
            }
            if variants.contains(&"pca") {
                estimates.pca = pca_pose(&pixels.points);
            }
            if estimates.refined.is_some() {
                refine_seconds += estimates.refine_seconds;
                refine_steps += estimates.refine_steps;
                refined_instances += 1;
            }
            for (k, v) in variants.iter().enumerate() {
                let chosen = match *v {
                    "explicit" => estimates.explicit,
                    "implicit" => estimates.implicit,
                    "refined" => estimates.refined,
                    _ => estimates.pca,
                };
                per_variant[k].push(PredictedObject {
                    class_id: det.class_id,
                    pose: chosen.map(|(pose, _)| pose.to_matrix()),
                    scales: chosen.map_or(Vector3::repeat(1.0 / 3f64.sqrt()), |(_, s)| {
                        Vector3::new(s[0], s[1], s[2])
                    }),
                    score: det.score,
                    bbox: det.bbox,
                });
            }
        }
        for (k, predictions) in per_variant.into_iter().enumerate() {
            let frame = FrameResult {
                image_path: path_text.clone(),
                gt: gt.clone(),
                predictions,
            };
            write_results_file(&targets[k], &frame)?;
        }
        let rate = (index + 1) as f64 / start.elapsed().as_secs_f64().max(1e-9);
        progress.update(index + 1, files.len(), &format!(", {rate:.2} images/s"));
    }

    let iou_mode: IouMode = config.eval.iou_mode.parse().map_err(anyhow::Error::msg)?;
    let mut summaries = Vec::new();
    for v in &variants {
        let dir = out.join(v);
        let (frames, _) = load_results_dir(&dir.join("results"), false)?;
        let mut evaluator = NocsEvaluator::new(EvalOptions {
            iou_mode,
            ..EvalOptions::default()
        });
        for f in &frames {
            evaluator.add(f);
        }
        let metrics = evaluator.finish();
        let report = Report::new(&metrics);
        dualpose_data::write_atomically(&dir.join("report.json"), report.to_json().as_bytes())?;
        let md = format!(
            "# Evaluation: {v}\n\nCheckpoint `{}` (step {}), {} images of `{}`, IoU mode `{}`.\n\n```\n{}```\n",
            dir.display(),
            state.step,
            frames.len(),
            detections_dir.display(),
            config.eval.iou_mode,
            report.table()
        );
        dualpose_data::write_atomically(&dir.join("report.md"), md.as_bytes())?;
        write_curves_png(&metrics, &dir.join("curves.png"))?;
        println!("\n== {v} ({} images) ==\n{}", frames.len(), report.table());
        summaries.push(VariantSummary {
            variant: (*v).to_string(),
            iou25: report.nocs.iou25,
            iou50: report.nocs.iou50,
            iou75: report.nocs.iou75,
            deg5_cm2: report.nocs.deg5_cm2,
            deg5_cm5: report.nocs.deg5_cm5,
            deg10_cm2: report.nocs.deg10_cm2,
            deg10_cm5: report.nocs.deg10_cm5,
            combined_iou50_10deg_20pct: report.combined.iou50_10deg_20pct,
        });
    }
    let mut table = String::from(
        "| variant | IoU25 | IoU50 | IoU75 | 5°2cm | 5°5cm | 10°2cm | 10°5cm | IoU50 10° 20 % |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for s in &summaries {
        table.push_str(&format!(
            "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |\n",
            s.variant,
            s.iou25,
            s.iou50,
            s.iou75,
            s.deg5_cm2,
            s.deg5_cm5,
            s.deg10_cm2,
            s.deg10_cm5,
            s.combined_iou50_10deg_20pct
        ));
    }
    if refined_instances > 0 {
        table.push_str(&format!(
            "\nrefinement: {refined_instances} instances, {:.3} s and {:.1} iterations per instance\n",
            refine_seconds / refined_instances as f64,
            refine_steps as f64 / refined_instances as f64
        ));
    }
    println!("\n{table}");
    dualpose_data::write_atomically(&out.join("summary.md"), table.as_bytes())?;
    dualpose_data::write_atomically(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&summaries)?.as_bytes(),
    )?;
    println!("results and reports in {}", out.display());
    Ok(())
}

/// The frame's own instances of classes 1 to 6 as detections with score 1.
fn ground_truth_detections(paths: &FramePaths) -> Result<Vec<dualpose_data::nocs::Detection>> {
    let mask = dualpose_data::nocs::read_mask(&paths.mask)?;
    let meta = dualpose_data::nocs::read_meta(&paths.meta)?;
    let width = mask.width as usize;
    let mut out = Vec::new();
    for entry in meta.iter().filter(|e| e.class_id > 0) {
        let bits: Vec<bool> = mask.ids.iter().map(|&id| id == entry.instance_id).collect();
        let mut b = [i64::MAX, i64::MAX, i64::MIN, i64::MIN];
        for (i, _) in bits.iter().enumerate().filter(|(_, on)| **on) {
            let (y, x) = ((i / width) as i64, (i % width) as i64);
            b = [b[0].min(y), b[1].min(x), b[2].max(y + 1), b[3].max(x + 1)];
        }
        if b[0] == i64::MAX {
            continue;
        }
        out.push(dualpose_data::nocs::Detection {
            class_id: i64::from(entry.class_id),
            score: 1.0,
            bbox: b,
            mask: bits,
        });
    }
    Ok(out)
}
