//! f64 tests of the host tables: quadrature, Legendre functions, analytic coefficients, round trips,
//! separated versus dense, the pyshtools reference, anchor interpolation and pooling weights.

mod common;

use std::f64::consts::PI;

use common::max_abs_diff;
use dualpose_sphere::tables::{self, DenseTables, LegendreTable, SeparatedTables};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn grid_map(n: usize, f: impl Fn(f64, f64) -> f64) -> Vec<f64> {
    let mut map = vec![0.0; n * n];
    for (i, phi) in tables::longitudes(n).into_iter().enumerate() {
        for (j, theta) in tables::colatitudes(n).into_iter().enumerate() {
            map[i * n + j] = f(theta, phi);
        }
    }
    map
}

#[test]
fn quadrature_weights_match_the_n8_fixture() {
    let expected = [
        0.0,
        0.177964680962,
        0.247619047619,
        0.393463890467,
        0.361904761905,
        0.393463890467,
        0.247619047619,
        0.177964680962,
    ];
    let w = tables::quadrature_weights(8);
    assert!(max_abs_diff(&w, &expected) < 1e-12, "{w:?}");
    // The official a_j = w_j * (2 pi / n) / (2 sqrt(2) pi / n).
    let a_expected = [
        0.0,
        0.125840032720,
        0.175093107722,
        0.278220985101,
        0.255905311287,
        0.278220985101,
        0.175093107722,
        0.125840032720,
    ];
    let a: Vec<f64> = w.iter().map(|w| w / 2f64.sqrt()).collect();
    assert!(max_abs_diff(&a, &a_expected) < 1e-12, "{a:?}");
}

#[test]
fn quadrature_weights_sum_to_two_and_vanish_at_the_pole() {
    for n in [4, 8, 16, 32, 64] {
        let w = tables::quadrature_weights(n);
        assert_eq!(w[0], 0.0);
        assert!((w.iter().sum::<f64>() - 2.0).abs() < 1e-13, "n = {n}");
    }
}

#[test]
fn quadrature_integrates_polynomials_in_cos_theta_up_to_degree_2b_minus_1() {
    for n in [8, 16, 64] {
        let b = n / 2;
        let w = tables::quadrature_weights(n);
        let thetas = tables::colatitudes(n);
        for degree in 0..2 * b {
            let numeric: f64 = thetas
                .iter()
                .zip(&w)
                .map(|(t, w)| w * t.cos().powi(degree as i32))
                .sum();
            // int_{-1}^{1} x^d dx
            let exact = if degree % 2 == 0 {
                2.0 / (degree + 1) as f64
            } else {
                0.0
            };
            assert!(
                (numeric - exact).abs() < 1e-13,
                "n = {n}, degree = {degree}"
            );
        }
    }
}

#[test]
fn legendre_values_match_the_fixture_at_cos_0_3() {
    let expected: [&[f64]; 4] = [
        &[0.282094791774],
        &[0.466779808299, 0.102100502452],
        &[0.548151619794, 0.218106820839, 0.033734172986],
        &[
            0.557344385877,
            0.340321237293,
            0.085265914354,
            0.010767890841,
        ],
    ];
    let table = LegendreTable::at_colatitude(4, 0.3);
    for (l, row) in expected.iter().enumerate() {
        for (m, value) in row.iter().enumerate() {
            assert!((table.get(l, m) - value).abs() < 1e-12, "l = {l}, m = {m}");
        }
    }
}

#[test]
fn legendre_functions_are_discretely_orthonormal_on_n16() {
    let n = 16;
    let bandwidth = n / 2;
    let w = tables::quadrature_weights(n);
    let rows: Vec<LegendreTable> = tables::colatitudes(n)
        .into_iter()
        .map(|t| LegendreTable::at_colatitude(bandwidth, t))
        .collect();
    for m in 0..bandwidth {
        for l in m..bandwidth {
            for l2 in m..bandwidth {
                let dot: f64 = rows
                    .iter()
                    .zip(&w)
                    .map(|(p, w)| w * 2.0 * PI * p.get(l, m) * p.get(l2, m))
                    .sum();
                let expected = if l == l2 { 1.0 } else { 0.0 };
                assert!(
                    (dot - expected).abs() < 1e-14,
                    "m = {m}, l = {l}, l' = {l2}"
                );
            }
        }
    }
}

#[test]
fn legendre_recurrence_is_stable_at_high_degree() {
    // Discrete orthonormality of the highest orders at n = 128 (L = 64): any instability of the
    // recurrence would show here first.
    let n = 128;
    let bandwidth = n / 2;
    let w = tables::quadrature_weights(n);
    let rows: Vec<LegendreTable> = tables::colatitudes(n)
        .into_iter()
        .map(|t| LegendreTable::at_colatitude(bandwidth, t))
        .collect();
    for m in [0, 31, 62, 63] {
        for l in m..bandwidth {
            let norm: f64 = rows
                .iter()
                .zip(&w)
                .map(|(p, w)| w * 2.0 * PI * p.get(l, m).powi(2))
                .sum();
            assert!((norm - 1.0).abs() < 1e-12, "m = {m}, l = {l}: {norm}");
        }
    }
}

#[test]
fn flat_index_round_trips() {
    for k in 0..4096 {
        let (l, m) = tables::degree_order(k);
        assert!(m.unsigned_abs() as usize <= l);
        assert_eq!(tables::coefficient_index(l, m), k);
    }
}

#[test]
fn analytic_signals_have_the_expected_coefficients_on_n16() {
    let n = 16;
    let dense = DenseTables::new(n).unwrap();
    let s3 = (4.0 * PI / 3.0).sqrt();
    let cases: Vec<(&str, Vec<f64>, usize, f64)> = vec![
        ("1", grid_map(n, |_, _| 1.0), 0, (4.0 * PI).sqrt()),
        ("cos theta", grid_map(n, |t, _| t.cos()), 2, s3),
        (
            "sin theta cos phi",
            grid_map(n, |t, p| t.sin() * p.cos()),
            3,
            s3,
        ),
        (
            "sin theta sin phi",
            grid_map(n, |t, p| t.sin() * p.sin()),
            1,
            s3,
        ),
        (
            "3 cos^2 theta - 1",
            grid_map(n, |t, _| 3.0 * t.cos().powi(2) - 1.0),
            6,
            (16.0 * PI / 5.0).sqrt(),
        ),
    ];
    for (name, map, k, value) in cases {
        let c = dense.analyse(&map);
        for (index, coefficient) in c.iter().enumerate() {
            let expected = if index == k { value } else { 0.0 };
            assert!(
                (coefficient - expected).abs() < 1e-13,
                "{name}: c[{index}] = {coefficient}, expected {expected}"
            );
        }
    }
    assert!(((4.0 * PI).sqrt() - 3.544907701811).abs() < 1e-12);
    assert!((s3 - 2.046653415893).abs() < 1e-12);
    assert!(((16.0 * PI / 5.0).sqrt() - 3.170661838085).abs() < 1e-12);
}

#[test]
fn synthesis_then_analysis_is_the_identity_on_coefficients() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for n in [8, 16, 32] {
        let dense = DenseTables::new(n).unwrap();
        let k_count = (n / 2) * (n / 2);
        let c: Vec<f64> = (0..k_count).map(|_| rng.random_range(-1.0..1.0)).collect();
        let back = dense.analyse(&dense.synthesise(&c));
        assert!(max_abs_diff(&c, &back) < 1e-13, "n = {n}");
    }
}

#[test]
fn synthesis_times_analysis_is_the_identity_matrix_at_n64() {
    // S A = I on every 16th coefficient column (the full product is 1024 x 4096 x 1024).
    let n = 64;
    let dense = DenseTables::new(n).unwrap();
    let (p_count, k_count) = (n * n, 1024);
    let mut worst: f64 = 0.0;
    for k2 in (0..k_count).step_by(16) {
        let column: Vec<f64> = (0..p_count)
            .map(|p| dense.analysis_t[k2 * p_count + p])
            .collect();
        // (S A)[k, k2] = sum_p S[k, p] A[p, k2] = sum_p S^T[p, k] A^T[k2, p]
        for k in 0..k_count {
            let value: f64 = (0..p_count)
                .map(|p| dense.synthesis_t[p * k_count + k] * column[p])
                .sum();
            let expected = if k == k2 { 1.0 } else { 0.0 };
            worst = worst.max((value - expected).abs());
        }
    }
    assert!(worst < 1e-13, "max |SA - I| = {worst}");
}

#[test]
fn analysis_after_synthesis_is_a_projector_on_arbitrary_grids() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let n = 16;
    let dense = DenseTables::new(n).unwrap();
    let map: Vec<f64> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let once = dense.synthesise(&dense.analyse(&map));
    let twice = dense.synthesise(&dense.analyse(&once));
    assert!(max_abs_diff(&once, &twice) < 1e-13);
    assert!(
        max_abs_diff(&once, &map) > 1e-2,
        "a random grid is not band-limited"
    );
}

#[test]
fn separated_tables_equal_dense_tables() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for n in [8, 16, 32, 64] {
        let dense = DenseTables::new(n).unwrap();
        let separated = SeparatedTables::new(n).unwrap();
        let positions = separated.flat_to_padded();
        let map: Vec<f64> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let flat = dense.analyse(&map);
        let padded = separated.analyse(&map);
        let gathered: Vec<f64> = positions.iter().map(|&p| padded[p]).collect();
        assert!(max_abs_diff(&flat, &gathered) < 1e-14, "analysis, n = {n}");
        // Padding entries (l < |m|) are exact zeros.
        let used: std::collections::HashSet<usize> = positions.iter().copied().collect();
        for (p, value) in padded.iter().enumerate() {
            if !used.contains(&p) {
                assert_eq!(*value, 0.0, "padding entry {p}, n = {n}");
            }
        }
        let mut scattered = vec![0.0; padded.len()];
        for (k, &p) in positions.iter().enumerate() {
            scattered[p] = flat[k];
        }
        let from_dense = dense.synthesise(&flat);
        let from_separated = separated.synthesise(&scattered);
        assert!(
            max_abs_diff(&from_dense, &from_separated) < 1e-13,
            "synthesis, n = {n}"
        );
    }
}

#[derive(serde::Deserialize)]
struct Fixture {
    cases: Vec<FixtureCase>,
}

#[derive(serde::Deserialize)]
struct FixtureCase {
    kind: String,
    n: usize,
    grid_lon_colat: Vec<f64>,
    coefficients: Vec<f64>,
}

fn pyshtools_fixture() -> Fixture {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/fixtures/pyshtools_dh.json"
    );
    let text = std::fs::read_to_string(path).expect("fixture tests/fixtures/pyshtools_dh.json");
    serde_json::from_str(&text).expect("valid fixture JSON")
}

#[test]
fn analysis_and_synthesis_match_pyshtools() {
    let fixture = pyshtools_fixture();
    let mut seen = std::collections::BTreeSet::new();
    for case in &fixture.cases {
        let dense = DenseTables::new(case.n).unwrap();
        match case.kind.as_str() {
            "analysis" => {
                let ours = dense.analyse(&case.grid_lon_colat);
                let err = max_abs_diff(&ours, &case.coefficients);
                assert!(err < 1e-13, "analysis n = {}: {err}", case.n);
            }
            "synthesis" => {
                let ours = dense.synthesise(&case.coefficients);
                let err = max_abs_diff(&ours, &case.grid_lon_colat);
                assert!(err < 1e-12, "synthesis n = {}: {err}", case.n);
            }
            other => panic!("unknown fixture kind {other}"),
        }
        seen.insert((case.kind.clone(), case.n));
    }
    assert!(seen.contains(&("analysis".to_string(), 64)));
    assert!(seen.contains(&("synthesis".to_string(), 16)));
}

/// The official interpolation: for each degree, find the bracketing anchors with a sorted search
/// and interpolate linearly between them.
fn searchsorted_interpolation(anchors: usize, bandwidth: usize) -> Vec<f64> {
    let anchor_x: Vec<f64> = (0..anchors)
        .map(|a| a as f64 / (anchors - 1) as f64)
        .collect();
    let mut matrix = vec![0.0; anchors * bandwidth];
    for l in 0..bandwidth {
        let x = l as f64 / (bandwidth - 1) as f64;
        // index of the first anchor >= x (searchsorted, side = left)
        let right = anchor_x.iter().position(|&a| a >= x).unwrap_or(anchors - 1);
        let right = right.max(1); // the "HACK": l = 0 uses the first interval
        let left = right - 1;
        let t = (x - anchor_x[left]) / (anchor_x[right] - anchor_x[left]);
        matrix[left * bandwidth + l] += 1.0 - t;
        matrix[right * bandwidth + l] += t;
    }
    matrix
}

#[test]
fn anchor_interpolation_reproduces_the_official_search() {
    for (anchors, bandwidth) in [(8, 32), (8, 16), (8, 8), (4, 4), (2, 2), (4, 16)] {
        let ours = tables::anchor_interpolation(anchors, bandwidth).unwrap();
        let official = searchsorted_interpolation(anchors, bandwidth);
        assert!(
            max_abs_diff(&ours, &official) < 1e-14,
            "K = {anchors}, L = {bandwidth}"
        );
        // Every degree's weights sum to one (partition of unity).
        for l in 0..bandwidth {
            let sum: f64 = (0..anchors).map(|a| ours[a * bandwidth + l]).sum();
            assert!((sum - 1.0).abs() < 1e-14);
        }
    }
    let identity = tables::anchor_interpolation(8, 8).unwrap();
    for a in 0..8 {
        for l in 0..8 {
            assert_eq!(identity[a * 8 + l], if a == l { 1.0 } else { 0.0 });
        }
    }
    assert!(tables::anchor_interpolation(1, 4).is_err());
    assert!(tables::anchor_interpolation(9, 8).is_err());
}

#[test]
fn pooling_of_a_constant_gives_cos_pi_over_2n() {
    for (n, expected) in [
        (64, 0.999698818696),
        (32, 0.998795456205),
        (16, 0.995184726672),
        (8, 0.980785280403),
    ] {
        let fine = tables::pooling_fine_weights(n);
        let coarse = tables::pooling_coarse_factors(n);
        for (big_j, factor) in coarse.iter().enumerate() {
            // 2x2 block of ones: 2 * (s_2J + s_2J+1) * 1/(4 s'_J)
            let value = 2.0 * (fine[2 * big_j] + fine[2 * big_j + 1]) * factor;
            assert!((value - expected).abs() < 1e-12, "n = {n}, J = {big_j}");
        }
        assert!(((PI / (2 * n) as f64).cos() - expected).abs() < 1e-12);
    }
}

#[test]
fn init_std_matches_the_official_formula() {
    // 1 / (pi sqrt(L C_in)) for the first layer of each stream (n = 64, L = 32).
    assert!((tables::init_std(64, 1) - 1.0 / (PI * 32f64.sqrt())).abs() < 1e-15);
    assert!((tables::init_std(64, 3) - 1.0 / (PI * 96f64.sqrt())).abs() < 1e-15);
    assert!((tables::init_std(8, 256) - 1.0 / (PI * 1024f64.sqrt())).abs() < 1e-15);
}

#[test]
fn invalid_grids_are_rejected() {
    assert!(DenseTables::new(6).is_ok());
    assert!(DenseTables::new(2).is_err());
    assert!(SeparatedTables::new(7).is_err());
}
