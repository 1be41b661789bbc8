//! Golden values of the NOCS 3D IoU (evaluation.md section 2.5).

use dualpose_geometry::iou::{IouMode, asymmetric_iou, box_corners, iou_3d};
use dualpose_geometry::nalgebra::{Matrix3, Matrix4, Vector3};
use dualpose_geometry::rotation::{rot_x, rot_y};
use dualpose_geometry::similarity::Similarity;

fn extents() -> Vector3<f64> {
    Vector3::new(0.5, 0.7, 0.5).normalize()
}

fn pose(scale: f64, rotation: Matrix3<f64>, t: [f64; 3]) -> Matrix4<f64> {
    Similarity {
        scale,
        rotation,
        translation: Vector3::from(t),
    }
    .to_matrix()
}

/// (name, prediction relative to the GT at `base`, symmetric, legacy, fixed).
fn cases(base: [f64; 3]) -> Vec<(&'static str, Matrix4<f64>, bool)> {
    let shifted = |d: [f64; 3]| [base[0] + d[0], base[1] + d[1], base[2] + d[2]];
    vec![
        ("identical", pose(0.3, Matrix3::identity(), base), false),
        (
            "z + 1 cm",
            pose(0.3, Matrix3::identity(), shifted([0.0, 0.0, 0.01])),
            false,
        ),
        (
            "z + 3 cm",
            pose(0.3, Matrix3::identity(), shifted([0.0, 0.0, 0.03])),
            false,
        ),
        (
            "x + 1 cm",
            pose(0.3, Matrix3::identity(), shifted([0.01, 0.0, 0.0])),
            false,
        ),
        ("scale 0.33", pose(0.33, Matrix3::identity(), base), false),
        ("R_y(0.5)", pose(0.3, rot_y(0.5), base), false),
        ("R_y(0.5) symmetric", pose(0.3, rot_y(0.5), base), true),
        ("R_x(0.2) symmetric", pose(0.3, rot_x(0.2), base), true),
    ]
}

fn check(base: [f64; 3], expected: &[(f64, f64)]) {
    let gt = pose(0.3, Matrix3::identity(), base);
    let e = extents();
    for ((name, pred, symmetric), (legacy, fixed)) in cases(base).into_iter().zip(expected) {
        let got_legacy = iou_3d(&pred, &gt, &e, &e, symmetric, IouMode::Legacy);
        let got_fixed = iou_3d(&pred, &gt, &e, &e, symmetric, IouMode::Fixed);
        assert!(
            (got_legacy - legacy).abs() < 1e-6,
            "{name} legacy: {got_legacy} vs {legacy}"
        );
        assert!(
            (got_fixed - fixed).abs() < 1e-6,
            "{name} fixed: {got_fixed} vs {fixed}"
        );
    }
}

const GOLDEN_AT_08: [(f64, f64); 8] = [
    (1.0, 1.0),
    (0.909530, 0.875588),
    (0.754939, 0.668060),
    (0.950038, 0.875588),
    (0.859041, 0.751315),
    (0.621002, 0.543044),
    (0.872160, 0.797557),
    (0.776385, 0.708380),
];

#[test]
fn golden_table_at_z_08() {
    check([0.0, 0.0, 0.8], &GOLDEN_AT_08);
}

#[test]
fn legacy_is_invariant_to_a_common_diagonal_shift_only() {
    check([0.1, 0.1, 0.9], &GOLDEN_AT_08);
    // At z = 1.0 the legacy values change and the fixed ones do not.
    let gt = pose(0.3, Matrix3::identity(), [0.0, 0.0, 1.0]);
    let e = extents();
    let expect = [
        (
            pose(0.3, Matrix3::identity(), [0.0, 0.0, 1.01]),
            false,
            0.926404,
            0.875588,
        ),
        (
            pose(0.3, Matrix3::identity(), [0.0, 0.0, 1.03]),
            false,
            0.796797,
            0.668060,
        ),
        (
            pose(0.3, rot_y(0.5), [0.0, 0.0, 1.0]),
            false,
            0.677930,
            0.543044,
        ),
        (
            pose(0.3, rot_y(0.5), [0.0, 0.0, 1.0]),
            true,
            0.895580,
            0.797557,
        ),
    ];
    for (pred, symmetric, legacy, fixed) in expect {
        assert!((iou_3d(&pred, &gt, &e, &e, symmetric, IouMode::Legacy) - legacy).abs() < 1e-6);
        assert!((iou_3d(&pred, &gt, &e, &e, symmetric, IouMode::Fixed) - fixed).abs() < 1e-6);
    }
}

#[test]
fn nocs_issue_47_is_nan_in_legacy_and_an_eighth_in_fixed() {
    let p = pose(1.0, Matrix3::identity(), [1.0, 1.0, 1.0]);
    let big = Vector3::new(1.0, 1.0, 1.0);
    let small = Vector3::new(0.5, 0.5, 0.5);
    assert!(asymmetric_iou(&p, &p, &big, &small, IouMode::Legacy).is_nan());
    assert!((asymmetric_iou(&p, &p, &big, &small, IouMode::Fixed) - 0.125).abs() < 1e-12);
    // The symmetric maximum ignores NaN candidates: all-NaN gives 0.
    let spin_free = iou_3d(&p, &p, &big, &small, true, IouMode::Legacy);
    assert!(!spin_free.is_nan());
}

#[test]
fn fixed_variant_closed_forms() {
    let e = extents();
    let gt = pose(0.3, Matrix3::identity(), [0.0, 0.0, 0.8]);
    let extent_x = 0.3 * e.x;
    for delta in [0.005, 0.02, 0.05] {
        let pred = pose(0.3, Matrix3::identity(), [delta, 0.0, 0.8]);
        let expected = (extent_x - delta) / (extent_x + delta);
        assert!((asymmetric_iou(&pred, &gt, &e, &e, IouMode::Fixed) - expected).abs() < 1e-12);
    }
    for rho in [0.5, 0.8, 0.95] {
        let pred = pose(0.3 * rho, Matrix3::identity(), [0.0, 0.0, 0.8]);
        assert!(
            (asymmetric_iou(&pred, &gt, &e, &e, IouMode::Fixed) - rho * rho * rho).abs() < 1e-12
        );
    }
    // Disjoint boxes have zero IoU in both variants.
    let far = pose(0.3, Matrix3::identity(), [2.0, 0.0, 0.8]);
    assert_eq!(asymmetric_iou(&far, &gt, &e, &e, IouMode::Fixed), 0.0);
}

#[test]
fn corner_order_is_the_nocs_one() {
    let c = box_corners(&Vector3::new(2.0, 4.0, 6.0));
    assert_eq!(c[0], Vector3::new(1.0, 2.0, 3.0));
    assert_eq!(c[1], Vector3::new(1.0, 2.0, -3.0));
    assert_eq!(c[2], Vector3::new(-1.0, 2.0, 3.0));
    assert_eq!(c[5], Vector3::new(1.0, -2.0, -3.0));
    assert_eq!(c[7], Vector3::new(-1.0, -2.0, -3.0));
}
