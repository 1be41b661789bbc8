//! VOC all-point average precision.

use crate::sorting::argsort_descending;

/// AP of score-ranked detections (`compute_ap_from_matches_scores`): `matched[k]` says whether
/// prediction `k` is a true positive, `num_gt` is the number of GT entries it is measured against.
///
/// Recall is computed in `f32`, as the reference (`cumsum(...).astype(float32) / len(gt)`).
/// No predictions give 0; predictions with `num_gt == 0` give NaN.
pub fn average_precision(matched: &[bool], scores: &[f64], num_gt: usize) -> f64 {
    debug_assert_eq!(matched.len(), scores.len());
    let order = argsort_descending(scores);
    let mut precision = Vec::with_capacity(order.len() + 2);
    let mut recall = Vec::with_capacity(order.len() + 2);
    precision.push(0.0);
    recall.push(0.0);
    let mut true_positives = 0usize;
    for (k, &i) in order.iter().enumerate() {
        if matched[i] {
            true_positives += 1;
        }
        precision.push(true_positives as f64 / (k + 1) as f64);
        recall.push(f64::from(true_positives as f32 / num_gt as f32));
    }
    precision.push(0.0);
    recall.push(1.0);
    for i in (0..precision.len() - 1).rev() {
        precision[i] = precision[i].max(precision[i + 1]);
    }
    let mut ap = 0.0;
    for i in 1..recall.len() {
        // `!=` is true when either side is NaN, in Rust as in NumPy, so a NaN recall gives NaN.
        if recall[i - 1] != recall[i] {
            ap += (recall[i] - recall[i - 1]) * precision[i];
        }
    }
    ap
}
