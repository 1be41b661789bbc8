//! The greedy matchers of the reference evaluators, for one image and one class.
//!
//! Predictions are given in score order (best first); matrices are indexed `[prediction][gt]`.
//! A match result holds, per prediction, the index of its GT and, per GT, the index of its
//! prediction.

use crate::pose_error::PoseError;
use crate::sorting::{argsort_ascending, argsort_descending};

/// Matches of one threshold: `pred[i]` is the GT matched to prediction `i`, `gt[j]` the prediction
/// matched to GT `j`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Matches {
    /// Per prediction.
    pub pred: Vec<Option<usize>>,
    /// Per GT.
    pub gt: Vec<Option<usize>>,
}

impl Matches {
    fn new(num_pred: usize, num_gt: usize) -> Self {
        Self {
            pred: vec![None; num_pred],
            gt: vec![None; num_gt],
        }
    }

    fn link(&mut self, i: usize, j: usize) {
        self.pred[i] = Some(j);
        self.gt[j] = Some(i);
    }
}

/// GTs in descending IoU order (NaN first), cut at the first negative IoU (a `None` pose).
fn gts_by_iou(iou_row: &[f64]) -> Vec<usize> {
    let mut order = argsort_descending(iou_row);
    if let Some(cut) = order.iter().position(|&j| iou_row[j] < 0.0) {
        order.truncate(cut);
    }
    order
}

/// IoU matching at `threshold` (`compute_3d_matches`): for each prediction, the GTs in descending
/// IoU; matched GTs are skipped, `IoU < threshold` stops the search, a class mismatch is skipped,
/// and `IoU > threshold` (strict) matches. An IoU equal to the threshold neither matches nor
/// stops; a NaN IoU neither matches nor stops.
pub fn iou_matches(
    iou: &[Vec<f64>],
    pred_classes: &[i64],
    gt_classes: &[i64],
    threshold: f64,
) -> Matches {
    let mut m = Matches::new(iou.len(), gt_classes.len());
    for (i, row) in iou.iter().enumerate() {
        for j in gts_by_iou(row) {
            if m.gt[j].is_some() {
                continue;
            }
            if row[j] < threshold {
                break;
            }
            if pred_classes[i] != gt_classes[j] {
                continue;
            }
            if row[j] > threshold {
                m.link(i, j);
                break;
            }
        }
    }
    m
}

/// Pose matching at (`max_degrees`, `max_cm`) (`compute_RT_matches`): for each prediction, the GTs
/// in ascending `degrees + cm` (NaN last); matched or other-class GTs are skipped, errors above
/// either threshold are skipped (equal passes, NaN passes), and the first remaining GT matches.
/// `errors[i][j]` holds degrees and centimetres.
pub fn pose_matches(
    errors: &[Vec<PoseError>],
    pred_classes: &[i64],
    gt_classes: &[i64],
    max_degrees: f64,
    max_cm: f64,
) -> Matches {
    let mut m = Matches::new(errors.len(), gt_classes.len());
    for (i, row) in errors.iter().enumerate() {
        let sums: Vec<f64> = row.iter().map(|e| e.degrees + e.distance).collect();
        for j in argsort_ascending(&sums) {
            if m.gt[j].is_some() || pred_classes[i] != gt_classes[j] {
                continue;
            }
            if row[j].degrees > max_degrees || row[j].distance > max_cm {
                continue;
            }
            m.link(i, j);
            break;
        }
    }
    m
}

/// DualPoseNet's combined matching (`compute_combination_mAP`): for each prediction, the GTs in
/// descending IoU; matched GTs are skipped, the first GT failing any of `IoU >= min_iou`,
/// `degrees <= max_degrees`, `relative shift <= max_shift` stops the search, a class mismatch is
/// skipped, and otherwise the GT matches when any criterion holds (which only matters for NaN).
/// `errors[i][j].distance` is the translation error divided by the GT scale.
pub fn combined_matches(
    iou: &[Vec<f64>],
    errors: &[Vec<PoseError>],
    pred_classes: &[i64],
    gt_classes: &[i64],
    min_iou: f64,
    max_degrees: f64,
    max_shift: f64,
) -> Matches {
    let mut m = Matches::new(iou.len(), gt_classes.len());
    for (i, row) in iou.iter().enumerate() {
        for j in gts_by_iou(row) {
            if m.gt[j].is_some() {
                continue;
            }
            let e = errors[i][j];
            if row[j] < min_iou || e.degrees > max_degrees || e.distance > max_shift {
                break;
            }
            if pred_classes[i] != gt_classes[j] {
                continue;
            }
            if row[j] >= min_iou || e.degrees <= max_degrees || e.distance <= max_shift {
                m.link(i, j);
                break;
            }
        }
    }
    m
}
