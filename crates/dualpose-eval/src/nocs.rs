//! NOCS-style mAP (3D IoU and n degrees m cm) and DualPoseNet's combined metric.

use dualpose_geometry::iou::{IouMode, iou_3d};
use dualpose_geometry::nalgebra::{Matrix3, Matrix4};

use crate::ap::average_precision;
use crate::classes::{EVALUATED_CLASS_IDS, treated_as_symmetric};
use crate::matching::{combined_matches, iou_matches, pose_matches};
use crate::pose_error::{ArccosClip, PoseError, pose_error};
use crate::results::{FrameResult, GtObject, PredictedObject};
use crate::sorting::argsort_descending;

/// The IoU above which predictions and GTs take part in pose matching.
pub const POSE_IOU_THRESHOLD: f64 = 0.1;

/// Threshold grids.
#[derive(Debug, Clone, PartialEq)]
pub struct Thresholds {
    /// IoU thresholds (strict `>`).
    pub iou: Vec<f64>,
    /// Rotation thresholds in degrees (`<=`).
    pub degrees: Vec<f64>,
    /// Translation thresholds in centimetres (`<=`).
    pub shifts_cm: Vec<f64>,
    /// Combined metric: IoU thresholds (`>=`).
    pub combined_iou: Vec<f64>,
    /// Combined metric: rotation thresholds in degrees.
    pub combined_degrees: Vec<f64>,
    /// Combined metric: translation thresholds relative to the GT scale.
    pub combined_shifts: Vec<f64>,
}

impl Default for Thresholds {
    /// SPD's grids (IoU 0..1 step 0.01, degrees 0..60 plus 360, shifts 0..10 cm step 0.5 plus
    /// 100) and DualPoseNet's combined grid ({0.25, 0.5, 0.75} x {5, 10, 20} deg x {5, 10, 20} %).
    fn default() -> Self {
        let mut degrees: Vec<f64> = (0..=60).map(f64::from).collect();
        degrees.push(360.0);
        let mut shifts_cm: Vec<f64> = (0..=20).map(|i| f64::from(i) / 2.0).collect();
        shifts_cm.push(100.0);
        Self {
            iou: (0..=100).map(|i| f64::from(i) / 100.0).collect(),
            degrees,
            shifts_cm,
            combined_iou: vec![0.25, 0.5, 0.75],
            combined_degrees: vec![5.0, 10.0, 20.0],
            combined_shifts: vec![0.05, 0.10, 0.20],
        }
    }
}

/// Options of the evaluator.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EvalOptions {
    /// Which 3D IoU (for the NOCS and the combined metric).
    pub iou_mode: IouMode,
    /// Clipping of the rotation-error arccos (DualPoseNet's by default).
    pub clip: ArccosClip,
    /// The threshold grids.
    pub thresholds: Thresholds,
}

/// Concatenated matches and scores of one class over all images, for one family of thresholds.
#[derive(Debug, Clone, Default)]
struct Ranked {
    /// `matched[threshold][prediction]`.
    matched: Vec<Vec<bool>>,
    scores: Vec<f64>,
    num_gt: usize,
}

impl Ranked {
    fn new(thresholds: usize) -> Self {
        Self {
            matched: vec![Vec::new(); thresholds],
            scores: Vec::new(),
            num_gt: 0,
        }
    }

    fn aps(&self) -> Vec<f64> {
        self.matched
            .iter()
            .map(|m| average_precision(m, &self.scores, self.num_gt))
            .collect()
    }
}

#[derive(Debug, Clone)]
struct ClassAccumulator {
    iou: Ranked,
    pose: Ranked,
    combined: Ranked,
}

/// Accumulates result frames and computes the metrics.
#[derive(Debug, Clone)]
pub struct NocsEvaluator {
    options: EvalOptions,
    classes: Vec<ClassAccumulator>,
    num_images: usize,
}

/// Average precisions of one class (fractions in [0, 1], NaN where undefined).
#[derive(Debug, Clone, PartialEq)]
pub struct ClassAps {
    /// Per IoU threshold.
    pub iou: Vec<f64>,
    /// `pose[degree][shift]`.
    pub pose: Vec<Vec<f64>>,
    /// `combined[iou][degree][shift]`.
    pub combined: Vec<Vec<Vec<f64>>>,
    /// GT objects of the class (the sum over classes for the mean).
    pub num_gt: usize,
    /// Predictions of the class (the sum over classes for the mean).
    pub num_pred: usize,
}

/// The result of [`NocsEvaluator::finish`].
#[derive(Debug, Clone, PartialEq)]
pub struct NocsMetrics {
    /// Options used.
    pub options: EvalOptions,
    /// Number of frames evaluated.
    pub num_images: usize,
    /// Per evaluated class (ids 1..=6, in order).
    pub per_class: Vec<(i64, ClassAps)>,
    /// Mean over the six classes (NaN if any class is NaN).
    pub mean: ClassAps,
}

fn rotation_of(pose: &dualpose_geometry::nalgebra::Matrix4<f64>) -> Matrix3<f64> {
    pose.fixed_view::<3, 3>(0, 0).into_owned()
}

impl NocsEvaluator {
    /// An empty evaluator.
    pub fn new(options: EvalOptions) -> Self {
        let t = &options.thresholds;
        let accumulator = ClassAccumulator {
            iou: Ranked::new(t.iou.len()),
            pose: Ranked::new(t.degrees.len() * t.shifts_cm.len()),
            combined: Ranked::new(
                t.combined_iou.len() * t.combined_degrees.len() * t.combined_shifts.len(),
            ),
        };
        Self {
            classes: vec![accumulator; EVALUATED_CLASS_IDS.len()],
            options,
            num_images: 0,
        }
    }

    /// Adds one image.
    pub fn add(&mut self, frame: &FrameResult) {
        self.num_images += 1;
        for (slot, &class_id) in EVALUATED_CLASS_IDS.iter().enumerate() {
            let Some(class) = ClassFrame::new(frame, class_id, &self.options) else {
                continue;
            };
            let thresholds = &self.options.thresholds;
            let acc = &mut self.classes[slot];
            class.add_iou(thresholds, acc);
            class.add_pose(thresholds, acc);
            class.add_combined(thresholds, acc);
        }
    }

    /// Computes every AP and the class means.
    pub fn finish(&self) -> NocsMetrics {
        let t = &self.options.thresholds;
        let (nd, ns) = (t.degrees.len(), t.shifts_cm.len());
        let (cd, cs) = (t.combined_degrees.len(), t.combined_shifts.len());
        let per_class: Vec<(i64, ClassAps)> = EVALUATED_CLASS_IDS
            .iter()
            .zip(&self.classes)
            .map(|(&id, acc)| {
                let pose_flat = acc.pose.aps();
                let combined_flat = acc.combined.aps();
                let aps = ClassAps {
                    iou: acc.iou.aps(),
                    pose: pose_flat.chunks(ns).map(<[f64]>::to_vec).collect(),
                    combined: combined_flat
                        .chunks(cd * cs)
                        .map(|block| block.chunks(cs).map(<[f64]>::to_vec).collect())
                        .collect(),
                    num_gt: acc.iou.num_gt,
                    num_pred: acc.iou.scores.len(),
                };
                debug_assert_eq!(aps.pose.len(), nd);
                (id, aps)
            })
            .collect();
        let n = per_class.len() as f64;
        let mean_of =
            |f: &dyn Fn(&ClassAps) -> f64| per_class.iter().map(|(_, a)| f(a)).sum::<f64>() / n;
        let mean = ClassAps {
            iou: (0..t.iou.len()).map(|i| mean_of(&|a| a.iou[i])).collect(),
            pose: (0..nd)
                .map(|d| (0..ns).map(|s| mean_of(&|a| a.pose[d][s])).collect())
                .collect(),
            combined: (0..t.combined_iou.len())
                .map(|i| {
                    (0..cd)
                        .map(|d| (0..cs).map(|s| mean_of(&|a| a.combined[i][d][s])).collect())
                        .collect()
                })
                .collect(),
            num_gt: per_class.iter().map(|(_, a)| a.num_gt).sum(),
            num_pred: per_class.iter().map(|(_, a)| a.num_pred).sum(),
        };
        NocsMetrics {
            options: self.options.clone(),
            num_images: self.num_images,
            per_class,
            mean,
        }
    }
}

fn index_of(grid: &[f64], value: f64) -> Option<usize> {
    grid.iter().position(|&v| (v - value).abs() < 1e-9)
}

impl NocsMetrics {
    /// IoU AP of `aps` at threshold `tau`, if the grid has it.
    pub fn iou_at(&self, aps: &ClassAps, tau: f64) -> Option<f64> {
        index_of(&self.options.thresholds.iou, tau).map(|i| aps.iou[i])
    }

    /// Pose AP at (`degrees`, `cm`), if the grids have them.
    pub fn pose_at(&self, aps: &ClassAps, degrees: f64, cm: f64) -> Option<f64> {
        let t = &self.options.thresholds;
        Some(aps.pose[index_of(&t.degrees, degrees)?][index_of(&t.shifts_cm, cm)?])
    }

    /// Combined AP at (`iou`, `degrees`, relative `shift`), if the grids have them.
    pub fn combined_at(&self, aps: &ClassAps, iou: f64, degrees: f64, shift: f64) -> Option<f64> {
        let t = &self.options.thresholds;
        Some(
            aps.combined[index_of(&t.combined_iou, iou)?][index_of(&t.combined_degrees, degrees)?]
                [index_of(&t.combined_shifts, shift)?],
        )
    }
}

/// One class of one image: its predictions by descending score, its ground truths, and the
/// IoU and pose-error matrices between them (-1 where a pose is missing).
struct ClassFrame<'a> {
    preds: Vec<&'a PredictedObject>,
    gts: Vec<&'a GtObject>,
    pred_classes: Vec<i64>,
    gt_classes: Vec<i64>,
    /// IoU per (prediction, ground truth), stored as float32 as the reference does.
    iou: Vec<Vec<f64>>,
    /// Pose errors per (prediction, ground truth): degrees and metres.
    errors: Vec<Vec<PoseError>>,
}

/// `value` for every (prediction, ground truth) pair with their poses and the ground truth's
/// symmetry, `missing` where either pose is missing.
fn pairwise<T: Copy>(
    preds: &[&PredictedObject],
    gts: &[&GtObject],
    symmetric: &[bool],
    missing: T,
    value: impl Fn(&PredictedObject, &GtObject, &Matrix4<f64>, &Matrix4<f64>, bool) -> T,
) -> Vec<Vec<T>> {
    preds
        .iter()
        .map(|p| {
            gts.iter()
                .zip(symmetric)
                .map(|(g, &sym)| match (&p.pose, &g.pose) {
                    (Some(pp), Some(gp)) => value(p, g, pp, gp, sym),
                    _ => missing,
                })
                .collect()
        })
        .collect()
}

impl<'a> ClassFrame<'a> {
    /// The class `class_id` of `frame`; `None` when the image has neither a prediction nor a
    /// ground truth of it.
    fn new(frame: &'a FrameResult, class_id: i64, options: &EvalOptions) -> Option<Self> {
        let gts: Vec<_> = frame.gt.iter().filter(|g| g.class_id == class_id).collect();
        let preds: Vec<_> = frame
            .predictions
            .iter()
            .filter(|p| p.class_id == class_id)
            .collect();
        if gts.is_empty() && preds.is_empty() {
            return None;
        }
        let scores: Vec<f64> = preds.iter().map(|p| p.score).collect();
        let preds: Vec<_> = argsort_descending(&scores)
            .into_iter()
            .map(|i| preds[i])
            .collect();
        let symmetric: Vec<bool> = gts
            .iter()
            .map(|g| treated_as_symmetric(class_id, g.handle_visible))
            .collect();
        let iou = pairwise(&preds, &gts, &symmetric, -1.0, |p, g, pp, gp, sym| {
            f64::from(iou_3d(pp, gp, &p.scales, &g.scales, sym, options.iou_mode) as f32)
        });
        let missing = PoseError {
            degrees: -1.0,
            distance: -1.0,
        };
        let errors = pairwise(&preds, &gts, &symmetric, missing, |_, _, pp, gp, sym| {
            pose_error(pp, gp, sym, options.clip)
        });
        Some(Self {
            pred_classes: preds.iter().map(|p| p.class_id).collect(),
            gt_classes: gts.iter().map(|g| g.class_id).collect(),
            preds,
            gts,
            iou,
            errors,
        })
    }

    /// IoU mAP over all predictions and ground truths of the class.
    fn add_iou(&self, thresholds: &Thresholds, acc: &mut ClassAccumulator) {
        for (t, &tau) in thresholds.iou.iter().enumerate() {
            let m = iou_matches(&self.iou, &self.pred_classes, &self.gt_classes, tau);
            acc.iou.matched[t].extend(m.pred.iter().map(Option::is_some));
        }
        acc.iou.scores.extend(self.preds.iter().map(|p| p.score));
        acc.iou.num_gt += self.gts.len();
    }

    /// Pose mAP over the predictions and ground truths matched at IoU 0.1 (centimetres).
    fn add_pose(&self, thresholds: &Thresholds, acc: &mut ClassAccumulator) {
        let prefilter = iou_matches(
            &self.iou,
            &self.pred_classes,
            &self.gt_classes,
            POSE_IOU_THRESHOLD,
        );
        let kept_pred: Vec<usize> = (0..self.preds.len())
            .filter(|&i| prefilter.pred[i].is_some())
            .collect();
        let kept_gt: Vec<usize> = (0..self.gts.len())
            .filter(|&j| prefilter.gt[j].is_some())
            .collect();
        let pose_errors: Vec<Vec<PoseError>> = kept_pred
            .iter()
            .map(|&i| {
                kept_gt
                    .iter()
                    .map(|&j| PoseError {
                        degrees: self.errors[i][j].degrees,
                        distance: self.errors[i][j].distance * 100.0,
                    })
                    .collect()
            })
            .collect();
        let kept_pred_classes: Vec<i64> = kept_pred.iter().map(|&i| self.pred_classes[i]).collect();
        let kept_gt_classes: Vec<i64> = kept_gt.iter().map(|&j| self.gt_classes[j]).collect();
        let shifts = thresholds.shifts_cm.len();
        for (d, &degrees) in thresholds.degrees.iter().enumerate() {
            for (s, &cm) in thresholds.shifts_cm.iter().enumerate() {
                let m = pose_matches(
                    &pose_errors,
                    &kept_pred_classes,
                    &kept_gt_classes,
                    degrees,
                    cm,
                );
                acc.pose.matched[d * shifts + s].extend(m.pred.iter().map(Option::is_some));
            }
        }
        acc.pose
            .scores
            .extend(kept_pred.iter().map(|&i| self.preds[i].score));
        acc.pose.num_gt += kept_gt.len();
    }

    /// The combined metric: translation relative to the ground truth's scale, no pre-filter.
    fn add_combined(&self, thresholds: &Thresholds, acc: &mut ClassAccumulator) {
        let relative: Vec<Vec<PoseError>> = self
            .errors
            .iter()
            .map(|row| {
                row.iter()
                    .zip(&self.gts)
                    .map(|(e, g)| {
                        let scale = g
                            .pose
                            .map_or(f64::NAN, |p| rotation_of(&p).determinant().cbrt());
                        // DualPoseNet stores these errors as float32 before comparing.
                        PoseError {
                            degrees: f64::from(e.degrees as f32),
                            distance: f64::from((e.distance / scale) as f32),
                        }
                    })
                    .collect()
            })
            .collect();
        let (nd, ns) = (
            thresholds.combined_degrees.len(),
            thresholds.combined_shifts.len(),
        );
        for (a, &tau) in thresholds.combined_iou.iter().enumerate() {
            for (d, &degrees) in thresholds.combined_degrees.iter().enumerate() {
                for (s, &shift) in thresholds.combined_shifts.iter().enumerate() {
                    let m = combined_matches(
                        &self.iou,
                        &relative,
                        &self.pred_classes,
                        &self.gt_classes,
                        tau,
                        degrees,
                        shift,
                    );
                    acc.combined.matched[(a * nd + d) * ns + s]
                        .extend(m.pred.iter().map(Option::is_some));
                }
            }
        }
        acc.combined
            .scores
            .extend(self.preds.iter().map(|p| p.score));
        acc.combined.num_gt += self.gts.len();
    }
}
