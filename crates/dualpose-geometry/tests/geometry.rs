//! Tests of rotations, similarity transforms, back-projection and alignment.

use dualpose_geometry::GeometryError;
use dualpose_geometry::nalgebra::{Matrix3, Matrix4, Vector3};
use dualpose_geometry::rotation::{
    canonicalise_symmetric, geodesic_angle, matrix_to_quat_wxyz, quat_wxyz_to_matrix, rot_x, rot_y,
    rot_z,
};
use dualpose_geometry::similarity::{Similarity, flip_pose_matrix, z180};
use dualpose_geometry::umeyama::{AlignmentFailure, RansacConfig, ransac_umeyama, umeyama};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_rotation(rng: &mut impl Rng) -> Matrix3<f64> {
    rot_z(rng.random_range(-3.0..3.0))
        * rot_y(rng.random_range(-3.0..3.0))
        * rot_x(rng.random_range(-3.0..3.0))
}

fn max_abs(m: Matrix3<f64>) -> f64 {
    m.iter().fold(0.0, |a, v| a.max(v.abs()))
}

#[test]
fn quaternion_round_trip_and_sign_convention() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..500 {
        let r = random_rotation(&mut rng);
        let q = matrix_to_quat_wxyz(&r);
        assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(max_abs(quat_wxyz_to_matrix(q) - r) < 1e-12);
        if r.trace() > 0.0 {
            assert!(q[0] > 0.0, "w must be positive when the trace is");
        } else {
            let d = [r[(0, 0)], r[(1, 1)], r[(2, 2)]];
            let mut i = 0;
            if d[1] > d[0] {
                i = 1;
            }
            if d[2] > d[i] {
                i = 2;
            }
            assert!(
                q[1 + i] > 0.0,
                "the component of the largest diagonal entry is positive"
            );
        }
    }
    // Hand-checkable: 90 degrees about z is (cos 45, 0, 0, sin 45).
    let q = matrix_to_quat_wxyz(&rot_z(std::f64::consts::FRAC_PI_2));
    let h = std::f64::consts::FRAC_1_SQRT_2;
    assert!(
        (q[0] - h).abs() < 1e-12
            && q[1].abs() < 1e-12
            && q[2].abs() < 1e-12
            && (q[3] - h).abs() < 1e-12
    );
    // 180 degrees about x: trace -1, x dominant.
    let q = matrix_to_quat_wxyz(&rot_x(std::f64::consts::PI));
    assert!((q[1] - 1.0).abs() < 1e-12 && q[0].abs() < 1e-12);
}

#[test]
fn symmetric_canonicalisation_is_invariant_about_y() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..200 {
        let pose = random_rotation(&mut rng);
        // r is camera -> object (the transpose of the pose); a spin about the object's y axis.
        let r = pose.transpose();
        let canonical = canonicalise_symmetric(&r).expect("a generic rotation");
        let spun = (pose * rot_y(rng.random_range(-3.0..3.0))).transpose();
        assert!(max_abs(canonicalise_symmetric(&spun).expect("generic") - canonical) < 1e-9);
        assert!((canonical[(0, 2)] - canonical[(2, 0)]).abs() < 1e-12);
        assert!(canonical[(0, 0)] + canonical[(2, 2)] >= -1e-12);
        // The object's y axis in the camera frame is unchanged.
        assert!((canonical.transpose().column(1) - pose.column(1)).norm() < 1e-12);
        assert!((canonical.determinant() - 1.0).abs() < 1e-12);
    }
    // A half turn about x (and any spin of it about y) has no canonical form: r00 + r22 = 0 and
    // r02 = r20, where the official code divides by zero.
    let flip = rot_x(std::f64::consts::PI);
    assert!(canonicalise_symmetric(&flip).is_none());
    assert!(canonicalise_symmetric(&(rot_y(0.7) * flip)).is_none());
    assert!(canonicalise_symmetric(&rot_x(std::f64::consts::PI - 1e-3)).is_some());
}

#[test]
fn similarity_matrix_round_trip_and_validation() {
    let s = Similarity {
        scale: 0.3,
        rotation: rot_y(0.4) * rot_x(0.2),
        translation: Vector3::new(0.1, -0.2, 0.9),
    };
    let m = s.to_matrix();
    assert_eq!(
        [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]],
        [0.0, 0.0, 0.0, 1.0]
    );
    let back = Similarity::from_matrix(&m).expect("valid pose");
    assert!((back.scale - 0.3).abs() < 1e-14);
    assert!(max_abs(back.rotation - s.rotation) < 1e-14);
    let p = Vector3::new(0.3, 0.1, -0.2);
    assert!((s.inverse().apply(&s.apply(&p)) - p).norm() < 1e-14);

    let mut bad = m;
    bad[(3, 2)] = 1e-9;
    assert!(matches!(
        Similarity::from_matrix(&bad),
        Err(GeometryError::NotHomogeneous { .. })
    ));
    let mut mirrored = m;
    mirrored[(0, 0)] = -mirrored[(0, 0)];
    mirrored[(1, 0)] = -mirrored[(1, 0)];
    mirrored[(2, 0)] = -mirrored[(2, 0)];
    assert!(matches!(
        Similarity::from_matrix(&mirrored),
        Err(GeometryError::NonPositiveDeterminant { .. })
    ));

    // The flip is its own inverse and matches z_180 @ RT.
    assert_eq!(s.flipped().flipped().to_matrix(), m);
    let f = flip_pose_matrix(&m);
    assert!((f - s.flipped().to_matrix()).abs().max() < 1e-15);
    assert_eq!(z180() * z180(), Matrix3::identity());
}

#[test]
fn backprojection_inverts_projection_in_both_frames() {
    let k = dualpose_geometry::datasets::nocs::REAL;
    let p = k.backproject(400.0, 100.0, 0.75);
    let (u, v) = k.project(&p).expect("in front");
    assert!((u - 400.0).abs() < 1e-12 && (v - 100.0).abs() < 1e-12);
    let flipped = k.backproject_flipped(400.0, 100.0, 0.75);
    assert_eq!(flipped, z180() * p);
    // The principal point back-projects onto the optical axis.
    assert_eq!(
        dualpose_geometry::datasets::nocs::CAMERA.backproject(319.5, 239.5, 2.0),
        Vector3::new(0.0, 0.0, 2.0)
    );
    assert!(k.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
}

fn synthetic_pair(
    rng: &mut impl Rng,
    n: usize,
    truth: &Similarity,
) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let source: Vec<_> = (0..n)
        .map(|_| {
            Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.2..0.2),
            )
        })
        .collect();
    let target = source.iter().map(|p| truth.apply(p)).collect();
    (source, target)
}

#[test]
fn umeyama_recovers_an_exact_similarity() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..50 {
        let truth = Similarity {
            scale: rng.random_range(50.0..400.0),
            rotation: random_rotation(&mut rng),
            translation: Vector3::new(
                rng.random_range(-100.0..100.0),
                3.0,
                rng.random_range(500.0..900.0),
            ),
        };
        let (source, target) = synthetic_pair(&mut rng, 40, &truth);
        let fit = umeyama(&source, &target).expect("fit");
        assert!((fit.scale - truth.scale).abs() / truth.scale < 1e-10);
        assert!(geodesic_angle(&fit.rotation, &truth.rotation) < 1e-7);
        assert!((fit.translation - truth.translation).norm() < 1e-7);
    }
}

#[test]
fn umeyama_returns_a_proper_rotation_for_mirrored_data() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let truth = Similarity::identity();
    let (source, mut target) = synthetic_pair(&mut rng, 30, &truth);
    for p in &mut target {
        p.x = -p.x;
    }
    let fit = umeyama(&source, &target).expect("fit");
    assert!(
        (fit.rotation.determinant() - 1.0).abs() < 1e-10,
        "the reflection fix keeps det(R) = +1"
    );
}

#[test]
fn umeyama_rejects_bad_input() {
    let p = vec![Vector3::new(1.0, 2.0, 3.0); 5];
    assert_eq!(
        umeyama(&p, &p[..4]),
        Err(GeometryError::LengthMismatch {
            source_len: 5,
            target_len: 4
        })
    );
    assert_eq!(
        umeyama(&p[..2], &p[..2]),
        Err(GeometryError::TooFewPoints { needed: 3, got: 2 })
    );
    assert_eq!(umeyama(&p, &p), Err(GeometryError::Degenerate));
    let mut q = p.clone();
    q[0].x = f64::NAN;
    assert!(matches!(
        umeyama(&q, &p),
        Err(GeometryError::NonFinite { .. })
    ));
}

#[test]
fn ransac_ignores_outliers_and_reports_failure() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let truth = Similarity {
        scale: 250.0,
        rotation: rot_y(0.7) * rot_x(-0.3),
        translation: Vector3::new(20.0, -40.0, 700.0),
    };
    let (source, mut target) = synthetic_pair(&mut rng, 400, &truth);
    for p in target.iter_mut().take(120) {
        *p += Vector3::new(
            rng.random_range(-300.0..300.0),
            rng.random_range(-300.0..300.0),
            150.0,
        );
    }
    let fit =
        ransac_umeyama(&source, &target, &RansacConfig::default(), &mut rng).expect("alignment");
    assert!(geodesic_angle(&fit.similarity.rotation, &truth.rotation).to_degrees() < 0.01);
    assert!((fit.similarity.translation - truth.translation).norm() < 1e-6);
    assert!(fit.inlier_ratio > 0.65 && fit.inlier_ratio <= 0.7 + 1e-12);
    assert!(fit.hypotheses < 128, "the confidence test stops early");

    // Pure noise: no hypothesis explains a tenth of the points.
    let noise: Vec<_> = (0..300)
        .map(|_| {
            Vector3::new(
                rng.random_range(-1e3..1e3),
                rng.random_range(-1e3..1e3),
                rng.random_range(-1e3..1e3),
            )
        })
        .collect();
    match ransac_umeyama(&source[..300], &noise, &RansacConfig::default(), &mut rng) {
        Err(AlignmentFailure::NoAlignment { best_ratio, .. }) => assert!(best_ratio < 0.1),
        other => panic!("expected no alignment, got {other:?}"),
    }
}

#[test]
fn pose_matrices_are_homogeneous_with_the_scaled_rotation_and_the_translation() {
    assert_eq!(
        Similarity::identity().to_matrix(),
        Matrix4::<f64>::identity()
    );
    let rotation = rot_z(0.3) * rot_x(-0.7);
    let pose = Similarity {
        scale: 2.5,
        rotation,
        translation: Vector3::new(0.1, -0.2, 0.9),
    };
    let m = pose.to_matrix();
    for r in 0..3 {
        for c in 0..3 {
            assert!(
                (m[(r, c)] - 2.5 * rotation[(r, c)]).abs() < 1e-12,
                "({r}, {c})"
            );
        }
        assert_eq!(
            m[(r, 3)],
            pose.translation[r],
            "translation in the last column"
        );
        assert_eq!(m[(3, r)], 0.0, "last row");
    }
    assert_eq!(m[(3, 3)], 1.0);
    // A point maps as s R x + t, and the matrix comes back to the pose.
    let x = Vector3::new(0.3, 0.4, -0.5);
    let mapped = m * x.push(1.0);
    let expected = 2.5 * rotation * x + pose.translation;
    assert!((mapped.xyz() - expected).norm() < 1e-12);
    let back = Similarity::from_matrix(&m).expect("a similarity");
    assert!((back.scale - 2.5).abs() < 1e-12);
    assert!((back.rotation - rotation).norm() < 1e-12);
    assert!((back.translation - pose.translation).norm() < 1e-12);
}

#[test]
fn intrinsics_parse_from_four_numbers_and_refuse_the_rest() {
    use dualpose_geometry::camera::Intrinsics;
    let k: Intrinsics = "591.0125, 590.16775,322.525,244.11084".parse().unwrap();
    assert_eq!(
        (k.fx, k.fy, k.cx, k.cy),
        (591.0125, 590.16775, 322.525, 244.11084)
    );
    let err = |text: &str| text.parse::<Intrinsics>().unwrap_err();
    assert!(err("1,2,3").contains("(4 numbers), got 3"));
    assert!(err("1,x,3,4").contains("`x` is not a number"));
    assert!(err("0,1,3,4").contains("positive focal lengths"));
}
