//! A checkpoint on a NOCS-format test split: detections (or ground-truth masks), the prediction
//! pipeline per detection and variant, one NOCS results pickle per image and variant (a rerun
//! skips finished images), then the metrics report of each variant and a summary.

use std::path::{Path, PathBuf};
use std::time::Instant;

use dualpose_data::instance::masked_pixels;
use dualpose_data::nocs::{
    Detection, FramePaths, find_frame, ground_truth_detections, read_color, read_depth,
    read_detections,
};
use dualpose_eval::nocs::EvalOptions;
use dualpose_eval::report::{score_frames, score_loaded};
use dualpose_eval::results::{FrameResult, PredictedObject, load_results_dir, write_results_file};
use dualpose_geometry::iou::IouMode;
use dualpose_geometry::nalgebra::{Matrix4, Vector3};
use dualpose_geometry::pca::pca_pose;
use serde::Serialize;

use super::unreadable::Unreadable;
use super::{EvalRequest, EvalSummary, Variant};
use crate::config::NocsTest;
use crate::error::{Context, Result, TrainError, fail};
use crate::predict::{PoseEstimate, PoseEstimator, object_rng};
use crate::progress::Progress;

/// One NOCS evaluation run.
pub(crate) struct NocsEval<'a> {
    /// The test split.
    pub split: &'a NocsTest,
    /// The network.
    pub predictor: &'a dyn PoseEstimator,
    /// The variants, in report order.
    pub variants: &'a [Variant],
    /// The command's options.
    pub request: &'a EvalRequest,
    /// Seed of the point sampling (`optim.seed`, mixed with the image index).
    pub seed: u64,
    /// 3D IoU variant of the metrics.
    pub iou_mode: IouMode,
    /// The checkpoint's step, for the reports.
    pub step: usize,
    /// Output folder.
    pub out: &'a Path,
    /// What to do with a frame that cannot be read.
    pub policy: dualpose_data::check::FramePolicy,
}

/// The summary figures of one variant (`summary.json`): `iou25` ... with the configured
/// `iou_mode`, beside the legacy and the fixed 3D IoU's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct VariantSummary {
    variant: String,
    iou_mode: String,
    iou25: f64,
    iou50: f64,
    iou75: f64,
    legacy_iou25: f64,
    legacy_iou50: f64,
    legacy_iou75: f64,
    fixed_iou25: f64,
    fixed_iou50: f64,
    fixed_iou75: f64,
    deg5_cm2: f64,
    deg5_cm5: f64,
    deg10_cm2: f64,
    deg10_cm5: f64,
    combined_iou50_10deg_20pct: f64,
}

/// Refinement totals over the evaluated instances.
#[derive(Debug, Default)]
struct RefineTotals {
    seconds: f64,
    steps: usize,
    instances: usize,
}

/// The image's frame and the detections to evaluate.
struct Frame {
    image_path: String,
    gt: Vec<dualpose_eval::results::GtObject>,
    color: dualpose_data::nocs::RgbImage,
    depth: dualpose_data::nocs::DepthMap,
    detections: Vec<Detection>,
}

impl NocsEval<'_> {
    /// Runs the evaluation: results for every image not done yet, then the reports.
    pub(crate) fn run(&self, progress: &dyn Progress) -> Result<EvalSummary> {
        let detections_dir = self.split.root.join(&self.split.detections);
        let mut files: Vec<PathBuf> = dualpose_eval::results::result_files(&detections_dir)
            .with_context(|| format!("listing the detections in {}", detections_dir.display()))?;
        if files.is_empty() {
            fail!(NotFound[&detections_dir];
                "no detection pickles (*.pkl) under {}",
                detections_dir.display()
            );
        }
        if let Some(n) = self.request.limit {
            files.truncate(n);
        }
        for v in self.variants {
            let dir = self.out.join(v.name()).join("results");
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let task = progress.task("eval", "images");
        let start = Instant::now();
        let mut totals = RefineTotals::default();
        let mut unreadable = Unreadable::new(self.policy, files.len(), &detections_dir);
        let redo = Unreadable::previous(self.out);
        for (index, file) in files.iter().enumerate() {
            let name = file
                .file_name()
                .map(|n| n.to_os_string())
                .unwrap_or_default();
            let targets: Vec<PathBuf> = self
                .variants
                .iter()
                .map(|v| self.out.join(v.name()).join("results").join(&name))
                .collect();
            let frame = file.display().to_string();
            if !self.request.overwrite
                && targets.iter().all(|t| t.is_file())
                && !redo.contains(&frame)
            {
                task.update(index + 1, files.len(), "already done");
                continue;
            }
            if let Err(e) = self.evaluate_image(file, index, &targets, &mut totals) {
                unreadable
                    .frame_failed(e, &frame, file, || write_misses(file, &targets).is_ok())?;
            }
            let rate = (index + 1) as f64 / start.elapsed().as_secs_f64().max(1e-9);
            task.update(index + 1, files.len(), &format!("{rate:.2} images/s"));
        }
        drop(task);
        let note = unreadable.finish(self.out)?;
        self.reports(&detections_dir, &totals, &note)
    }

    /// Reads an image's detections and frame (checking their sizes agree).
    fn load_frame(&self, file: &Path) -> Result<Frame> {
        let detections = read_detections(file)?;
        let (image_path, gt) = FrameResult::ground_truth(&detections.dict)
            .map_err(|m| TrainError::invalid(format!("{}: {m}", file.display())))?;
        let path_text = detections.image_path.clone().unwrap_or(image_path);
        let prefix = find_frame(&self.split.root, &path_text).ok_or_else(|| {
            TrainError::not_found(
                self.split.root.join(&path_text),
                format!(
                    "{}: image_path `{path_text}` not found under {}",
                    file.display(),
                    self.split.root.display()
                ),
            )
        })?;
        let paths = FramePaths::new(&prefix);
        let color = read_color(&paths.color)?;
        let depth = read_depth(&paths.depth, true)?;
        if (depth.width, depth.height) != (color.width, color.height) {
            fail!(
                "{} is {}x{} but its colour image {} is {}x{}",
                paths.depth.display(),
                depth.width,
                depth.height,
                paths.color.display(),
                color.width,
                color.height
            );
        }
        let used = if self.request.gt_masks {
            ground_truth_detections(&paths, color.width, color.height)?
        } else {
            if (color.width as usize, color.height as usize)
                != (detections.width, detections.height)
            {
                fail!(
                    "{}: masks are {}x{} but {} is {}x{}",
                    file.display(),
                    detections.width,
                    detections.height,
                    paths.color.display(),
                    color.width,
                    color.height
                );
            }
            detections.detections
        };
        Ok(Frame {
            image_path: path_text,
            gt,
            color,
            depth,
            detections: used,
        })
    }

    /// Predicts every detection of one image and writes a results file per variant.
    fn evaluate_image(
        &self,
        file: &Path,
        index: usize,
        targets: &[PathBuf],
        totals: &mut RefineTotals,
    ) -> Result<()> {
        let frame = self.load_frame(file)?;
        let intrinsics = self.split.style.intrinsics();
        let pixels: Vec<_> = frame
            .detections
            .iter()
            .map(|det| {
                masked_pixels(
                    &frame.color,
                    &frame.depth,
                    |i| det.mask[i],
                    None,
                    &intrinsics,
                )
            })
            .collect();
        let mut rngs: Vec<_> = (0..pixels.len())
            .map(|object| object_rng(self.seed, index, object))
            .collect();
        let classes: Vec<_> = frame
            .detections
            .iter()
            .map(|d| u8::try_from(d.class_id).ok())
            .collect();
        let predictions = self
            .predictor
            .predict_objects(&pixels, &classes, &mut rngs)?;
        let mut per_variant: Vec<Vec<PredictedObject>> = vec![Vec::new(); self.variants.len()];
        for ((det, pixels), prediction) in frame.detections.iter().zip(&pixels).zip(predictions) {
            if prediction.refined.is_some() {
                totals.seconds += prediction.refine_seconds;
                totals.steps += prediction.refinement.map_or(0, |r| r.2);
                totals.instances += 1;
            }
            for (k, v) in self.variants.iter().enumerate() {
                let chosen = match v {
                    Variant::Explicit => prediction.explicit,
                    Variant::Implicit => prediction.implicit,
                    Variant::Refined => prediction.refined,
                    Variant::Iterative => prediction.iterative,
                    Variant::RefinedIterative => prediction.refined_iterative,
                    Variant::VINet => prediction.vinet,
                    Variant::Pca => {
                        pca_pose(&pixels.points).map(|(pose, scales)| PoseEstimate { pose, scales })
                    }
                };
                per_variant[k].push(result_object(det, chosen));
            }
        }
        for (target, predictions) in targets.iter().zip(per_variant) {
            let result = FrameResult {
                image_path: frame.image_path.clone(),
                gt: frame.gt.clone(),
                predictions,
            };
            write_results_file(target, &result)?;
        }
        Ok(())
    }

    /// Scores variant `v`'s results with both 3D IoUs and writes its `report.json`,
    /// `curves.png` and `report.md`: its table for the console and its summary row.
    fn report_variant(
        &self,
        v: Variant,
        detections_dir: &Path,
    ) -> Result<(String, VariantSummary)> {
        let dir = self.out.join(v.name());
        let options = EvalOptions {
            iou_mode: self.iou_mode,
            ..EvalOptions::default()
        };
        // Read once, scored with both 3D IoUs.
        let results = dir.join("results");
        let (frames, bad) = load_results_dir(&results, false)?;
        let scored = score_loaded(&results, &frames, bad, options)?;
        scored.write(
            Some(&dir.join("report.json")),
            Some(&dir.join("curves.png")),
        )?;
        let report = &scored.report;
        let md = format!(
            "# Evaluation: {v}\n\nCheckpoint step {}, {} images of `{}`, IoU mode `{}`.\n\n```\n{}```\n",
            self.step,
            scored.frames,
            detections_dir.display(),
            self.iou_mode,
            report.table()
        );
        dualpose_data::write_atomically(&dir.join("report.md"), md.as_bytes())?;
        let table = format!("== {v} ({} images) ==\n{}", scored.frames, report.table());
        let other_mode = match self.iou_mode {
            IouMode::Legacy => IouMode::Fixed,
            IouMode::Fixed => IouMode::Legacy,
        };
        let other = EvalOptions {
            iou_mode: other_mode,
            ..EvalOptions::default()
        };
        let other = score_frames(&frames, other).1.nocs;
        let this = &report.nocs;
        let (legacy, fixed) = match self.iou_mode {
            IouMode::Legacy => (this, &other),
            IouMode::Fixed => (&other, this),
        };
        let summary = VariantSummary {
            variant: v.name().to_string(),
            iou_mode: self.iou_mode.to_string(),
            iou25: report.nocs.iou25,
            iou50: report.nocs.iou50,
            iou75: report.nocs.iou75,
            legacy_iou25: legacy.iou25,
            legacy_iou50: legacy.iou50,
            legacy_iou75: legacy.iou75,
            fixed_iou25: fixed.iou25,
            fixed_iou50: fixed.iou50,
            fixed_iou75: fixed.iou75,
            deg5_cm2: report.nocs.deg5_cm2,
            deg5_cm5: report.nocs.deg5_cm5,
            deg10_cm2: report.nocs.deg10_cm2,
            deg10_cm5: report.nocs.deg10_cm5,
            combined_iou50_10deg_20pct: report.combined.iou50_10deg_20pct,
        };
        Ok((table, summary))
    }

    /// The report of every variant and the side-by-side summary.
    fn reports(
        &self,
        detections_dir: &Path,
        totals: &RefineTotals,
        note: &str,
    ) -> Result<EvalSummary> {
        let mut summaries = Vec::new();
        let mut tables = Vec::new();
        for v in self.variants {
            let (table, summary) = self.report_variant(*v, detections_dir)?;
            tables.push((*v, table));
            summaries.push(summary);
        }
        let summary = summary_table(&summaries, totals) + note;
        dualpose_data::write_atomically(&self.out.join("summary.md"), summary.as_bytes())?;
        dualpose_data::write_atomically(
            &self.out.join("summary.json"),
            serde_json::to_string_pretty(&summaries)?.as_bytes(),
        )?;
        Ok(EvalSummary {
            out: self.out.to_path_buf(),
            tables,
            summary,
        })
    }
}

/// Writes the ground truth of an image whose frame cannot be read, with no prediction, as the
/// results of every variant: each of its objects is then a miss.
fn write_misses(file: &Path, targets: &[PathBuf]) -> Result<()> {
    let detections = read_detections(file)?;
    let (image_path, gt) = FrameResult::ground_truth(&detections.dict)
        .map_err(|m| TrainError::invalid(format!("{}: {m}", file.display())))?;
    let result = FrameResult {
        image_path: detections.image_path.unwrap_or(image_path),
        gt,
        predictions: Vec::new(),
    };
    for target in targets {
        write_results_file(target, &result)?;
    }
    Ok(())
}

/// The Markdown table of the variants' headline figures (and the refinement cost).
fn summary_table(summaries: &[VariantSummary], totals: &RefineTotals) -> String {
    let mut table = String::from(
        "| variant | IoU25 legacy | IoU50 legacy | IoU75 legacy | IoU25 fixed | IoU50 fixed | IoU75 fixed | 5°2cm | 5°5cm | 10°2cm | 10°5cm | IoU50 10° 20 % |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for s in summaries {
        table.push_str(&format!(
            "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |\n",
            s.variant,
            s.legacy_iou25,
            s.legacy_iou50,
            s.legacy_iou75,
            s.fixed_iou25,
            s.fixed_iou50,
            s.fixed_iou75,
            s.deg5_cm2,
            s.deg5_cm5,
            s.deg10_cm2,
            s.deg10_cm5,
            s.combined_iou50_10deg_20pct
        ));
    }
    if let Some(first) = summaries.first() {
        table.push_str(&format!(
            "\nThe 3D IoU both ways: `legacy` (the official evaluator's, with its axis bug, which every published NOCS-family number up to 2023 uses) and `fixed` (CATRE's corrected box); the pose and combined columns match with the `{}` IoU (`--iou`).\n",
            first.iou_mode
        ));
    }
    if totals.instances > 0 {
        table.push_str(&format!(
            "\nrefinement: {} instances, {:.3} s and {:.1} iterations per instance\n",
            totals.instances,
            totals.seconds / totals.instances as f64,
            totals.steps as f64 / totals.instances as f64
        ));
    }
    table
}

/// The results-file entry of one detection: the estimate's pose and extents, or, when there is
/// none (too few points for a pass, a degenerate alignment), the identity pose and unit scales,
/// which is what the official code writes (tools that read NOCS result pickles expect arrays).
fn result_object(det: &Detection, estimate: Option<PoseEstimate>) -> PredictedObject {
    PredictedObject {
        class_id: det.class_id,
        pose: Some(estimate.map_or(Matrix4::identity(), |e| e.pose.to_matrix())),
        scales: estimate.map_or(Vector3::repeat(1.0), |e| {
            Vector3::new(e.scales[0], e.scales[1], e.scales[2])
        }),
        score: det.score,
        bbox: det.bbox,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualpose_geometry::similarity::Similarity;

    #[test]
    fn a_detection_without_estimate_gets_the_identity_and_unit_scales() {
        let det = Detection {
            class_id: 6,
            score: 0.9,
            bbox: [1, 2, 3, 4],
            mask: Vec::new(),
        };
        let none = result_object(&det, None);
        assert_eq!(none.pose, Some(Matrix4::identity()));
        assert_eq!(none.scales, Vector3::repeat(1.0));
        assert_eq!(
            (none.class_id, none.score, none.bbox),
            (6, 0.9, [1, 2, 3, 4])
        );
        let pose = Similarity {
            scale: 0.2,
            ..Similarity::identity()
        };
        let some = result_object(
            &det,
            Some(PoseEstimate {
                pose,
                scales: [0.6, 0.64, 0.48],
            }),
        );
        assert_eq!(some.pose, Some(pose.to_matrix()));
        assert_eq!(some.scales, Vector3::new(0.6, 0.64, 0.48));
    }
}
