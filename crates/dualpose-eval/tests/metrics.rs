//! Golden and hand-computable cases of the NOCS-style evaluators (evaluation.md section 9).

use dualpose_eval::ap::average_precision;
use dualpose_eval::matching::{combined_matches, iou_matches, pose_matches};
use dualpose_eval::nocs::{EvalOptions, NocsEvaluator, NocsMetrics};
use dualpose_eval::pose_error::{ArccosClip, PoseError, pose_error};
use dualpose_eval::report::Report;
use dualpose_eval::results::{FrameResult, GtObject, PredictedObject};
use dualpose_geometry::iou::IouMode;
use dualpose_geometry::nalgebra::{Matrix3, Matrix4, Vector3};
use dualpose_geometry::rotation::{rot_x, rot_y, rot_z};
use dualpose_geometry::similarity::Similarity;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn pose(scale: f64, rotation: Matrix3<f64>, t: [f64; 3]) -> Matrix4<f64> {
    Similarity {
        scale,
        rotation,
        translation: Vector3::from(t),
    }
    .to_matrix()
}

fn extents() -> Vector3<f64> {
    Vector3::new(0.5, 0.7, 0.5).normalize()
}

fn gt(class_id: i64, p: Matrix4<f64>) -> GtObject {
    GtObject {
        class_id,
        pose: Some(p),
        scales: extents(),
        handle_visible: true,
        bbox: [0; 4],
    }
}

fn pred(class_id: i64, p: Matrix4<f64>, score: f64) -> PredictedObject {
    PredictedObject {
        class_id,
        pose: Some(p),
        scales: extents(),
        score,
        bbox: [0; 4],
    }
}

fn gt_pose(k: usize) -> Matrix4<f64> {
    pose(0.3, Matrix3::identity(), [0.5 * k as f64, 0.0, 1.0])
}

/// One image with one GT per class, each predicted exactly.
fn perfect_frame() -> FrameResult {
    let gt = (1..=6).map(|c| gt(c, gt_pose(c as usize))).collect();
    let predictions = (1..=6).map(|c| pred(c, gt_pose(c as usize), 0.9)).collect();
    FrameResult {
        image_path: "perfect".into(),
        gt,
        predictions,
    }
}

fn evaluate(frames: &[FrameResult]) -> NocsMetrics {
    let mut evaluator = NocsEvaluator::new(EvalOptions::default());
    for f in frames {
        evaluator.add(f);
    }
    evaluator.finish()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn rotation_error_golden_angles() {
    let i = pose(1.0, Matrix3::identity(), [0.0; 3]);
    let ry = pose(0.3, rot_y(0.5), [0.0; 3]);
    let rx = pose(0.3, rot_x(0.1), [0.0; 3]);
    for clip in [ArccosClip::DualPoseNet, ArccosClip::Nocs, ArccosClip::Both] {
        assert!((pose_error(&ry, &i, false, clip).degrees - 28.647890).abs() < 1e-6);
        assert!(pose_error(&ry, &i, true, clip).degrees.abs() < 1e-6);
        assert!((pose_error(&rx, &i, false, clip).degrees - 5.729578).abs() < 1e-6);
        assert!((pose_error(&rx, &i, true, clip).degrees - 5.729578).abs() < 1e-6);
    }
    let shifted = pose(0.3, Matrix3::identity(), [0.03, 0.04, 0.0]);
    assert!(close(
        pose_error(&shifted, &i, false, ArccosClip::DualPoseNet).distance,
        0.05
    ));
}

#[test]
fn unclipped_symmetric_arccos_gives_nan_that_passes_thresholds() {
    // Find a rotation whose y-axis cosine with itself rounds above 1.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let nan_pose = (0..100_000)
        .map(|_| {
            pose(
                rng.random_range(0.05..0.5),
                rot_z(rng.random()) * rot_y(rng.random()) * rot_x(rng.random()),
                [0.0, 0.0, 1.0],
            )
        })
        .find(|p| {
            pose_error(p, p, true, ArccosClip::DualPoseNet)
                .degrees
                .is_nan()
        })
        .expect("rounding pushes some cosines above 1");
    assert!(
        !pose_error(&nan_pose, &nan_pose, true, ArccosClip::Both)
            .degrees
            .is_nan()
    );
    assert!(
        !pose_error(&nan_pose, &nan_pose, false, ArccosClip::DualPoseNet)
            .degrees
            .is_nan(),
        "general branch is clipped"
    );
    let nan = PoseError {
        degrees: f64::NAN,
        distance: 0.0,
    };
    let m = pose_matches(&[vec![nan]], &[1], &[1], 0.0, 0.0);
    assert_eq!(
        m.pred,
        vec![Some(0)],
        "NaN degrees pass even a zero threshold"
    );
}

#[test]
fn average_precision_golden_and_edge_cases() {
    let ap = average_precision(&[true, false, true], &[0.9, 0.8, 0.7], 2);
    assert!((ap - 0.833333).abs() < 1e-6, "{ap}");
    assert_eq!(average_precision(&[], &[], 3), 0.0);
    assert_eq!(average_precision(&[], &[], 0), 0.0);
    assert!(average_precision(&[false], &[0.5], 0).is_nan());
    // Ties in score: the later index ranks first.
    assert!(close(
        average_precision(&[false, true], &[0.5, 0.5], 1),
        1.0
    ));
    assert!(close(
        average_precision(&[true, false], &[0.5, 0.5], 1),
        0.5
    ));
}

#[test]
fn iou_matching_is_strict_and_skips_matched_gts() {
    // IoU exactly at the threshold: no match (independent metric)...
    let m = iou_matches(&[vec![0.5]], &[1], &[1], 0.5);
    assert_eq!(m.pred, vec![None]);
    // ...but a match in the combined metric (>=).
    let ok = PoseError {
        degrees: 0.0,
        distance: 0.0,
    };
    let c = combined_matches(&[vec![0.5]], &[vec![ok]], &[1], &[1], 0.5, 5.0, 0.05);
    assert_eq!(c.pred, vec![Some(0)]);
    // A matched GT is skipped before the threshold test.
    let m = iou_matches(&[vec![0.9, 0.2], vec![0.95, 0.6]], &[1, 1], &[1, 1], 0.5);
    assert_eq!(
        (m.pred.clone(), m.gt.clone()),
        (vec![Some(0), Some(1)], vec![Some(0), Some(1)])
    );
    // A lower IoU stops the search; a NaN IoU (ordered first) neither matches nor stops.
    let m = iou_matches(&[vec![f64::NAN, 0.7]], &[1], &[1, 1], 0.5);
    assert_eq!(m.pred, vec![Some(1)]);
    // Class mismatches are skipped, negative IoUs (missing poses) are dropped.
    let m = iou_matches(&[vec![0.9, 0.8, -1.0]], &[2], &[1, 2, 2], 0.5);
    assert_eq!(m.pred, vec![Some(1)]);
}

#[test]
fn pose_matching_orders_by_degrees_plus_cm_and_accepts_equality() {
    let e = |d: f64, c: f64| PoseError {
        degrees: d,
        distance: c,
    };
    // GT 1 has the smaller sum, so it is taken although GT 0 also passes.
    let m = pose_matches(&[vec![e(1.0, 1.5), e(2.0, 0.0)]], &[1], &[1, 1], 5.0, 2.0);
    assert_eq!(m.pred, vec![Some(1)]);
    // Errors equal to the thresholds pass.
    let m = pose_matches(&[vec![e(5.0, 2.0)]], &[1], &[1], 5.0, 2.0);
    assert_eq!(m.pred, vec![Some(0)]);
    let m = pose_matches(&[vec![e(5.0, 2.0000001)]], &[1], &[1], 5.0, 2.0);
    assert_eq!(m.pred, vec![None]);
}

#[test]
fn combined_matching_breaks_at_the_first_failing_gt() {
    let e = |d: f64, s: f64| PoseError {
        degrees: d,
        distance: s,
    };
    // GT 0 has the higher IoU but a large rotation error: the search stops there even though GT 1
    // would pass every test.
    let c = combined_matches(
        &[vec![0.9, 0.8]],
        &[vec![e(30.0, 0.0), e(1.0, 0.01)]],
        &[1],
        &[1, 1],
        0.5,
        10.0,
        0.1,
    );
    assert_eq!(c.pred, vec![None]);
    // A matched GT is skipped, not a reason to stop.
    let c = combined_matches(
        &[vec![0.9, 0.1], vec![0.9, 0.8]],
        &[
            vec![e(1.0, 0.0), e(1.0, 0.0)],
            vec![e(30.0, 0.0), e(1.0, 0.01)],
        ],
        &[1, 1],
        &[1, 1],
        0.5,
        10.0,
        0.1,
    );
    assert_eq!(c.pred, vec![Some(0), Some(1)]);
}

#[test]
fn perfect_predictions_score_100_everywhere() {
    let metrics = evaluate(&[perfect_frame(), perfect_frame()]);
    let report = Report::new(&metrics);
    let n = &report.nocs;
    for v in [
        n.iou25,
        n.iou50,
        n.iou75,
        n.deg5_cm2,
        n.deg5_cm5,
        n.deg10_cm2,
        n.deg10_cm5,
    ] {
        assert!(close(v, 100.0), "{v}");
    }
    let c = &report.combined;
    for v in [
        c.iou75_5deg_5pct,
        c.iou75_10deg_5pct,
        c.iou75_5deg_10pct,
        c.iou50_5deg_20pct,
        c.iou50_10deg_10pct,
        c.iou50_10deg_20pct,
    ] {
        assert!(close(v, 100.0), "{v}");
    }
    assert_eq!(report.num_images, 2);
    assert_eq!(report.per_class.mug.num_gt, 2);
    // IoU 1.0 is never > 1.0, so the last IoU point is 0.
    assert!(close(*report.curves.map_vs_iou.last().expect("curve"), 0.0));
}

#[test]
fn a_missed_gt_halves_recall() {
    let mut frame = perfect_frame();
    frame
        .gt
        .push(gt(1, pose(0.3, Matrix3::identity(), [-2.0, 0.0, 2.0])));
    let metrics = evaluate(&[frame]);
    let bottle = &metrics.per_class[0].1;
    assert!(close(metrics.iou_at(bottle, 0.5).expect("grid"), 0.5));
    // The missed GT is not IoU-matched at 0.1, so the pose metric does not count it.
    assert!(close(metrics.pose_at(bottle, 5.0, 2.0).expect("grid"), 1.0));
    // The combined metric has no pre-filter.
    assert!(close(
        metrics.combined_at(bottle, 0.5, 10.0, 0.1).expect("grid"),
        0.5
    ));
    assert!(close(
        metrics.iou_at(&metrics.mean, 0.5).expect("grid"),
        (5.0 + 0.5) / 6.0
    ));
}

#[test]
fn score_order_decides_the_ap() {
    let far = pose(0.3, Matrix3::identity(), [3.0, 0.0, 1.0]);
    let frame = |fp_score: f64| {
        let mut f = perfect_frame();
        f.predictions.push(pred(2, far, fp_score));
        f
    };
    let bowl_ap = |m: &NocsMetrics| m.iou_at(&m.per_class[1].1, 0.5).expect("grid");
    assert!(
        close(bowl_ap(&evaluate(&[frame(0.95)])), 0.5),
        "a false positive ranked first"
    );
    assert!(
        close(bowl_ap(&evaluate(&[frame(0.5)])), 1.0),
        "a false positive ranked last"
    );
}

#[test]
fn symmetric_classes_and_hidden_mug_handles_ignore_rotation_about_y() {
    let spun = |k: usize| {
        let p = gt_pose(k);
        p * rot_y(2.0 * std::f64::consts::PI * 3.0 / 20.0).to_homogeneous()
    };
    let mut frame = perfect_frame();
    for p in &mut frame.predictions {
        p.pose = Some(spun(p.class_id as usize));
    }
    frame.gt[5].handle_visible = false;
    let metrics = evaluate(&[frame.clone()]);
    let ap = |m: &NocsMetrics, class: usize| {
        (
            m.iou_at(&m.per_class[class].1, 0.5).expect("grid"),
            m.pose_at(&m.per_class[class].1, 5.0, 2.0).expect("grid"),
        )
    };
    for class in [0, 1, 3, 5] {
        let (iou, pose) = ap(&metrics, class);
        assert!(
            close(iou, 1.0) && close(pose, 1.0),
            "class index {class}: {iou} {pose}"
        );
    }
    for class in [2, 4] {
        let (_, pose) = ap(&metrics, class);
        assert!(
            close(pose, 0.0),
            "a 54-degree spin fails 5 degrees for non-symmetric class index {class}"
        );
    }
    frame.gt[5].handle_visible = true;
    let (_, mug_pose) = ap(&evaluate(&[frame]), 5);
    assert!(
        close(mug_pose, 0.0),
        "a mug with a visible handle is not symmetric"
    );
}

#[test]
fn combined_translation_is_relative_to_the_gt_scale() {
    // A 1.5625 cm error (exact in binary) on a 0.3 m object is 5.2 %: fails 5 %, passes 10 %.
    let mut frame = perfect_frame();
    let shift = |p: Matrix4<f64>, dx: f64| {
        let mut q = p;
        q[(0, 3)] += dx;
        q
    };
    frame.predictions[0].pose = Some(shift(gt_pose(1), 0.015625));
    let m = evaluate(&[frame]);
    let bottle = &m.per_class[0].1;
    assert!(close(
        m.combined_at(bottle, 0.5, 10.0, 0.05).expect("grid"),
        0.0
    ));
    assert!(close(
        m.combined_at(bottle, 0.5, 10.0, 0.10).expect("grid"),
        1.0
    ));
    assert!(
        close(m.pose_at(bottle, 5.0, 2.0).expect("grid"), 1.0),
        "1.56 cm passes 2 cm"
    );
    assert!(close(m.pose_at(bottle, 5.0, 1.5).expect("grid"), 0.0));
}

#[test]
fn fixed_and_legacy_iou_modes_differ() {
    let mut frame = perfect_frame();
    for p in &mut frame.predictions {
        if let Some(q) = p.pose.as_mut() {
            q[(2, 3)] += 0.03;
        }
    }
    let mut legacy = NocsEvaluator::new(EvalOptions::default());
    legacy.add(&frame);
    let mut fixed = NocsEvaluator::new(EvalOptions {
        iou_mode: IouMode::Fixed,
        ..EvalOptions::default()
    });
    fixed.add(&frame);
    let (l, f) = (legacy.finish(), fixed.finish());
    // A 3 cm shift along z gives IoU 0.7966 (legacy, at z = 1) and 0.6681 (fixed): only legacy passes 0.75.
    assert!(close(l.iou_at(&l.mean, 0.75).expect("grid"), 1.0));
    assert!(close(f.iou_at(&f.mean, 0.75).expect("grid"), 0.0));
    assert!(close(f.iou_at(&f.mean, 0.65).expect("grid"), 1.0));
}
