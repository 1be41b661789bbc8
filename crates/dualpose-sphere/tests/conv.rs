//! Tests of the spherical convolution, PReLU and pooling layers: equivariance, the convolution
//! theorem, an independent f64 reference, gradients and initialisation.

mod common;

use std::f64::consts::PI;

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::prelude::*;
use common::*;
use dualpose_sphere::tables::{self, DenseTables, LegendreTable};
use dualpose_sphere::{SphericalConv, SphericalConvConfig, TransformKind, WeightedAveragePool};

const KINDS: [TransformKind; 2] = [TransformKind::Dense, TransformKind::Separated];

fn conv(
    n: usize,
    c_in: usize,
    c_out: usize,
    kind: TransformKind,
    prelu: bool,
    device: &Device,
) -> SphericalConv {
    SphericalConvConfig::new(n, c_in, c_out)
        .with_transform(kind)
        .with_prelu(prelu)
        .init(device)
        .unwrap()
}

/// Gives a layer a non-zero bias and distinct PReLU slopes so that the tests exercise them.
fn perturb(layer: SphericalConv, seed: u64) -> SphericalConv {
    let device = layer.bias.device();
    let [c_out] = layer.bias.dims();
    let mut layer = layer;
    layer.bias =
        burn::module::Param::from_tensor(tensor(&random_values(c_out, seed), [c_out], &device));
    if let Some(prelu) = layer.prelu.as_mut() {
        let slopes: Vec<f64> = random_values(c_out, seed + 1)
            .into_iter()
            .map(|v| 0.2 + 0.1 * v)
            .collect();
        prelu.alpha = burn::module::Param::from_tensor(tensor(&slopes, [c_out], &device));
    }
    layer
}

fn roll_lon(x: Tensor<4>, shift: usize) -> Tensor<4> {
    x.roll_dim(shift as i64, 0)
}

#[test]
fn two_layer_stack_commutes_with_longitude_rolls() {
    for (backend, device) in cpu_devices() {
        for kind in KINDS {
            let n = 16;
            let first = perturb(conv(n, 2, 4, kind, true, &device), 1);
            let second = perturb(conv(n, 4, 3, kind, false, &device), 2);
            let x = tensor(&random_values(n * n * 2 * 2, 3), [n, n, 2, 2], &device);
            let stack = |x: Tensor<4>| second.forward(first.forward(x));
            for shift in [1, 3, 8] {
                let a = values(stack(roll_lon(x.clone(), shift)));
                let b = values(roll_lon(stack(x.clone()), shift));
                let err = max_abs_diff(&a, &b);
                assert!(
                    err < 1e-5 * max_abs(&b).max(1.0),
                    "{backend} {kind} shift {shift}: {err}"
                );
            }
        }
    }
}

#[test]
fn pooled_stack_commutes_with_rolls_by_multiples_of_two_to_the_pools() {
    let device = cpu_device();
    for kind in KINDS {
        let n = 32;
        let c1 = perturb(conv(n, 1, 3, kind, true, &device), 4);
        let p1 = WeightedAveragePool::new(n, &device).unwrap();
        let c2 = perturb(conv(n / 2, 3, 3, kind, true, &device), 5);
        let p2 = WeightedAveragePool::new(n / 2, &device).unwrap();
        let c3 = perturb(conv(n / 4, 3, 2, kind, false, &device), 6);
        let net = |x: Tensor<4>| c3.forward(p2.forward(c2.forward(p1.forward(c1.forward(x)))));
        let x = tensor(&random_values(n * n * 2, 7), [n, n, 2, 1], &device);
        for coarse_shift in [1, 3] {
            let a = values(net(roll_lon(x.clone(), 4 * coarse_shift)));
            let b = values(roll_lon(net(x.clone()), coarse_shift));
            let err = max_abs_diff(&a, &b);
            assert!(
                err < 1e-5 * max_abs(&b).max(1.0),
                "{kind} roll {coarse_shift}: {err}"
            );
        }
        // A roll that is not a multiple of 4 breaks the exact commutation.
        let a = values(net(roll_lon(x.clone(), 2)));
        let b = values(net(x.clone()));
        assert!(max_abs_diff(&a, &b) > 1e-3);
    }
}

fn rotation_zyz(alpha: f64, beta: f64, gamma: f64) -> [[f64; 3]; 3] {
    let rz = |a: f64| {
        [
            [a.cos(), -a.sin(), 0.0],
            [a.sin(), a.cos(), 0.0],
            [0.0, 0.0, 1.0],
        ]
    };
    let ry = |b: f64| {
        [
            [b.cos(), 0.0, b.sin()],
            [0.0, 1.0, 0.0],
            [-b.sin(), 0.0, b.cos()],
        ]
    };
    let mul = |a: [[f64; 3]; 3], b: [[f64; 3]; 3]| {
        let mut c = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        c
    };
    mul(mul(rz(alpha), ry(beta)), rz(gamma))
}

/// `R^T p`, i.e. `R^{-1} p`.
fn inverse_rotate(r: &[[f64; 3]; 3], p: [f64; 3]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (i, o) in out.iter_mut().enumerate() {
        *o = (0..3).map(|k| r[k][i] * p[k]).sum();
    }
    out
}

/// Evaluates `sum_k c_k Y_k(R^{-1} p)` at every grid point of an `n x n` grid.
fn rotated_band_limited_map(
    n: usize,
    coefficients: &[f64],
    bandwidth: usize,
    r: &[[f64; 3]; 3],
) -> Vec<f64> {
    let mut map = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            let y = tables::real_harmonics_at(
                bandwidth,
                inverse_rotate(r, tables::grid_point(n, i, j)),
            );
            map[i * n + j] = y.iter().zip(coefficients).map(|(a, b)| a * b).sum();
        }
    }
    map
}

/// Random coefficients of bandwidth `limit`, zero-padded to `bandwidth`.
fn band_limited_coefficients(limit: usize, bandwidth: usize, seed: u64) -> Vec<f64> {
    let mut c = random_values(bandwidth * bandwidth, seed);
    for v in c.iter_mut().skip(limit * limit) {
        *v = 0.0;
    }
    c
}

/// Runs `net` on `f` and on `f o R^{-1}`, and returns (max error, max value) between the output
/// for the rotated input and the rotated output. The output is band-limited, so its rotation is
/// evaluated exactly from its coefficients.
fn rotation_error(
    n: usize,
    channels_in: usize,
    input_limit: usize,
    net: impl Fn(Tensor<4>) -> Tensor<4>,
    device: &Device,
) -> (f64, f64, f64) {
    let bandwidth = n / 2;
    let r = rotation_zyz(0.7, 1.1, -0.4);
    let identity = rotation_zyz(0.0, 0.0, 0.0);
    let coefficients: Vec<Vec<f64>> = (0..channels_in)
        .map(|c| band_limited_coefficients(input_limit, bandwidth, 40 + c as u64))
        .collect();
    let plain: Vec<Vec<f64>> = coefficients
        .iter()
        .map(|c| rotated_band_limited_map(n, c, bandwidth, &identity))
        .collect();
    let rotated: Vec<Vec<f64>> = coefficients
        .iter()
        .map(|c| rotated_band_limited_map(n, c, bandwidth, &r))
        .collect();
    let x = tensor(
        &pack_maps(n, 1, channels_in, &plain),
        [n, n, 1, channels_in],
        device,
    );
    let x_rot = tensor(
        &pack_maps(n, 1, channels_in, &rotated),
        [n, n, 1, channels_in],
        device,
    );
    let y = net(x);
    let channels_out = y.dims()[3];
    let y_maps = unpack_maps(n, 1, channels_out, &values(y));
    let y_rot_maps = unpack_maps(n, 1, channels_out, &values(net(x_rot)));
    let host = DenseTables::new(n).unwrap();
    let (mut err, mut scale, mut invariant_err) = (0.0f64, 0.0f64, 0.0f64);
    let weights = tables::pixel_weights(n);
    let mean =
        |m: &[f64]| -> f64 { (0..n * n).map(|p| weights[p % n] * m[p]).sum::<f64>() / (4.0 * PI) };
    for (out, out_rot) in y_maps.iter().zip(&y_rot_maps) {
        let expected = rotated_band_limited_map(n, &host.analyse(out), bandwidth, &r);
        err = err.max(max_abs_diff(out_rot, &expected));
        scale = scale.max(max_abs(&expected));
        invariant_err = invariant_err.max((mean(out_rot) - mean(out)).abs());
    }
    (err, scale, invariant_err / scale)
}

#[test]
fn linear_layer_is_equivariant_under_a_general_rotation() {
    let device = cpu_device();
    for kind in KINDS {
        let n = 32;
        let layer = perturb(conv(n, 2, 3, kind, false, &device), 9);
        let (err, scale, _) = rotation_error(n, 2, n / 2, |x| layer.forward(x), &device);
        assert!(err < 1e-5 * scale, "{kind}: error {err} on scale {scale}");
    }
}

#[test]
fn prelu_stack_is_approximately_equivariant() {
    let device = cpu_device();
    let n = 32;
    let first = perturb(conv(n, 1, 4, TransformKind::Separated, true, &device), 10);
    let second = conv(n, 4, 2, TransformKind::Separated, false, &device);
    let (err, scale, invariant) =
        rotation_error(n, 1, 8, |x| second.forward(first.forward(x)), &device);
    assert!(err < 5e-2 * scale, "map error {err} on scale {scale}");
    assert!(
        invariant < 1e-2,
        "global-average error {invariant} relative to the map scale"
    );
    // The PReLU genuinely breaks exact equivariance, so the test measures something.
    assert!(err > 1e-5 * scale);
}

#[test]
fn layer_matches_direct_integration_of_the_convolution() {
    // (f * h)(x) = 2 pi int f(y) h~(x . y) dy with h~(t) = sum_l h_l Pbar_l^0(t), integrated on a
    // finer grid (n_f = 64 >= 4L), against the spectral layer on n = 16.
    let device = cpu_device();
    let (n, fine) = (16, 64);
    let bandwidth = n / 2;
    for kind in KINDS {
        let layer = conv(n, 1, 1, kind, false, &device);
        let kernels = values(layer.degree_kernels()); // [L, 1, 1], includes the Funk-Hecke factor
        let factors = tables::degree_factors(bandwidth);
        let filter: Vec<f64> = kernels.iter().zip(&factors).map(|(k, g)| k / g).collect();
        let coefficients = band_limited_coefficients(bandwidth, bandwidth, 11);
        let identity = rotation_zyz(0.0, 0.0, 0.0);
        let f_coarse = rotated_band_limited_map(n, &coefficients, bandwidth, &identity);
        let f_fine = rotated_band_limited_map(fine, &coefficients, bandwidth, &identity);
        let q = tables::pixel_weights(fine);
        let x = tensor(&f_coarse, [n, n, 1, 1], &device);
        let ours = values(layer.forward(x));
        let mut err: f64 = 0.0;
        for i in 0..n {
            for j in 0..n {
                let px = tables::grid_point(n, i, j);
                let mut integral = 0.0;
                for a in 0..fine {
                    for b in 0..fine {
                        let py = tables::grid_point(fine, a, b);
                        let t = (px[0] * py[0] + px[1] * py[1] + px[2] * py[2]).clamp(-1.0, 1.0);
                        let legendre = LegendreTable::new(bandwidth, t, (1.0 - t * t).sqrt());
                        let h: f64 = (0..bandwidth).map(|l| filter[l] * legendre.get(l, 0)).sum();
                        integral += q[b] * f_fine[a * fine + b] * h;
                    }
                }
                err = err.max((2.0 * PI * integral - ours[i * n + j]).abs());
            }
        }
        let scale = max_abs(&ours);
        assert!(err < 1e-5 * scale, "{kind}: {err} on scale {scale}");
    }
}

#[test]
fn layer_matches_an_independent_f64_reference() {
    // Host f64: analysis, K_l[c_in, c_out] applied to every order of degree l, synthesis, bias, PReLU.
    let (n, batch, c_in, c_out) = (8, 2, 3, 2);
    let host = DenseTables::new(n).unwrap();
    let bandwidth = n / 2;
    for (backend, device) in cpu_devices() {
        for kind in KINDS {
            let layer = perturb(conv(n, c_in, c_out, kind, true, &device), 12);
            let kernels = values(layer.degree_kernels());
            let bias = values(layer.bias.val());
            let alpha = values(layer.prelu.as_ref().unwrap().alpha.val());
            let maps: Vec<Vec<f64>> = (0..batch * c_in)
                .map(|i| random_values(n * n, 200 + i as u64))
                .collect();
            let x = tensor(
                &pack_maps(n, batch, c_in, &maps),
                [n, n, batch, c_in],
                &device,
            );
            let ours = unpack_maps(n, batch, c_out, &values(layer.forward(x)));
            for b in 0..batch {
                let spectra: Vec<Vec<f64>> = (0..c_in)
                    .map(|c| host.analyse(&maps[b * c_in + c]))
                    .collect();
                for o in 0..c_out {
                    let mixed: Vec<f64> = (0..bandwidth * bandwidth)
                        .map(|k| {
                            let (l, _) = tables::degree_order(k);
                            (0..c_in)
                                .map(|c| kernels[(l * c_in + c) * c_out + o] * spectra[c][k])
                                .sum()
                        })
                        .collect();
                    let expected: Vec<f64> = host
                        .synthesise(&mixed)
                        .into_iter()
                        .map(|v| {
                            let v = v + bias[o];
                            if v >= 0.0 { v } else { alpha[o] * v }
                        })
                        .collect();
                    let err = max_abs_diff(&ours[b * c_out + o], &expected);
                    assert!(
                        err < 1e-5 * max_abs(&expected).max(1.0),
                        "{backend} {kind}: {err}"
                    );
                }
            }
        }
    }
}

#[test]
fn degree_kernels_interpolate_the_anchors_with_the_funk_hecke_factor() {
    let device = cpu_device();
    let layer = conv(64, 2, 3, TransformKind::Separated, true, &device);
    let weight = values(layer.weight.val()); // [2, 8, 3]
    let kernels = values(layer.degree_kernels()); // [32, 2, 3]
    let m = tables::anchor_interpolation(8, 32).unwrap();
    let g = tables::degree_factors(32);
    for l in 0..32 {
        for c in 0..2 {
            for o in 0..3 {
                let expected: f64 = (0..8)
                    .map(|a| g[l] * m[a * 32 + l] * weight[(c * 8 + a) * 3 + o])
                    .sum();
                assert!((kernels[(l * 2 + c) * 3 + o] - expected).abs() < 1e-5);
            }
        }
    }
    // Degree 31 sits exactly on the last anchor.
    let expected = g[31] * weight[7 * 3];
    assert!((kernels[31 * 6] - expected).abs() < 1e-5);
}

#[test]
fn initialisation_follows_the_official_truncated_normal() {
    let device = cpu_device();
    device.seed(5);
    let layer = SphericalConvConfig::new(64, 16, 32).init(&device).unwrap();
    assert_eq!(layer.weight.dims(), [16, 8, 32]);
    let w = values(layer.weight.val());
    let sigma = tables::init_std(64, 16);
    assert!(w.iter().all(|v| v.abs() <= 2.0 * sigma * (1.0 + 1e-6)));
    let mean = w.iter().sum::<f64>() / w.len() as f64;
    let std = (w.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / w.len() as f64).sqrt();
    // A normal truncated at +-2 sigma has standard deviation 0.8796 sigma.
    assert!(
        (std / sigma - 0.8796).abs() < 0.03,
        "std ratio {}",
        std / sigma
    );
    assert!(mean.abs() < 0.05 * sigma);
    assert!(values(layer.bias.val()).iter().all(|&b| b == 0.0));
    assert!(
        values(layer.prelu.unwrap().alpha.val())
            .iter()
            .all(|&a| (a - 0.1).abs() < 1e-7)
    );
    // 8 anchors are capped at L: the 8 x 8 grid (L = 4) has 4.
    let small = SphericalConvConfig::new(8, 2, 2).init(&device).unwrap();
    assert_eq!(small.weight.dims(), [2, 4, 2]);
    assert_eq!(small.num_params(), 2 * 4 * 2 + 2 + 2);
}

#[test]
fn invalid_configurations_are_rejected_with_clear_errors() {
    let device = cpu_device();
    let err = SphericalConvConfig::new(2, 1, 1).init(&device).unwrap_err();
    assert!(err.to_string().contains("grid size 2"), "{err}");
    let err = SphericalConvConfig::new(16, 0, 1)
        .init(&device)
        .unwrap_err();
    assert!(err.to_string().contains("channels_in"), "{err}");
    let err = SphericalConvConfig::new(16, 1, 1)
        .with_anchors(1)
        .init(&device)
        .unwrap_err();
    assert!(err.to_string().contains("anchors"), "{err}");
}

#[test]
fn pooling_reproduces_the_official_factor_and_shapes() {
    let device = cpu_device();
    for n in [8, 16, 32, 64] {
        let pool = WeightedAveragePool::new(n, &device).unwrap();
        let y = values(pool.forward(Tensor::ones([n, n, 2, 3], &device)));
        assert_eq!(y.len(), (n / 2) * (n / 2) * 6);
        let expected = (PI / (2 * n) as f64).cos();
        assert!(y.iter().all(|v| (v - expected).abs() < 1e-6), "n = {n}");
    }
    // A single bright pixel (lon 3, colat 5) on n = 8 lands in coarse pixel (1, 2) with weight
    // s_5 / (4 s'_2).
    let n = 8;
    let mut map = vec![0.0; n * n];
    map[3 * n + 5] = 1.0;
    let pool = WeightedAveragePool::new(n, &device).unwrap();
    let y = values(pool.forward(tensor(&map, [n, n, 1, 1], &device)));
    let expected = tables::pooling_fine_weights(8)[5] * tables::pooling_coarse_factors(8)[2];
    for (p, v) in y.iter().enumerate() {
        let target = if p == 4 + 2 { expected } else { 0.0 };
        assert!((v - target).abs() < 1e-7, "coarse pixel {p}: {v}");
    }
}

/// Loss `0.5 sum (y * r)^2` whose central differences are exact for a linear layer.
fn quadratic_loss(y: Tensor<4>, r: &Tensor<4>) -> Tensor<1> {
    (y * r.clone()).powi_scalar(2).sum() * 0.5
}

#[test]
fn autodiff_gradients_match_finite_differences() {
    let device = cpu_device().autodiff();
    let (n, batch, c_in, c_out) = (8, 2, 2, 3);
    for kind in KINDS {
        let layer = perturb(conv(n, c_in, c_out, kind, true, &device), 13);
        let x_values = random_values(n * n * batch * c_in, 14);
        let r = tensor(
            &random_values(n * n * batch * c_out, 15),
            [n, n, batch, c_out],
            &device,
        );
        let x = tensor(&x_values, [n, n, batch, c_in], &device).require_grad();
        let loss = quadratic_loss(layer.forward(x.clone()), &r);
        let grads = loss.backward();
        let grad_x = values(x.grad(&grads).expect("input gradient"));
        let grad_w = values(layer.weight.val().grad(&grads).expect("weight gradient"));
        let grad_alpha = values(
            layer
                .prelu
                .as_ref()
                .unwrap()
                .alpha
                .val()
                .grad(&grads)
                .unwrap(),
        );
        let params = GradientsParams::from_grads(grads, &layer);
        assert_eq!(
            params.len(),
            3,
            "weight, bias and PReLU slopes get gradients"
        );

        let plain = device.clone().without_autodiff();
        let eval = |layer: &SphericalConv, x_values: &[f64]| -> f64 {
            let layer = layer.valid();
            let x = tensor(x_values, [n, n, batch, c_in], &plain);
            let r = r.clone().without_autodiff();
            values(quadratic_loss(layer.forward(x), &r))[0]
        };
        let check = |numeric: f64, analytic: f64, what: &str| {
            let tol = 2e-2 * analytic.abs().max(numeric.abs()) + 2e-2;
            assert!(
                (numeric - analytic).abs() < tol,
                "{kind} {what}: numeric {numeric}, autodiff {analytic}"
            );
        };
        let eps = 1e-2;
        for index in [0, 37, 101, 255] {
            let mut plus = x_values.clone();
            let mut minus = x_values.clone();
            plus[index] += eps;
            minus[index] -= eps;
            let numeric = (eval(&layer, &plus) - eval(&layer, &minus)) / (2.0 * eps);
            check(numeric, grad_x[index], &format!("input {index}"));
        }
        let w_values = values(layer.weight.val());
        let w_shape = layer.weight.dims();
        for index in [0, 5, 11, 23] {
            let with = |delta: f64| {
                let mut w = w_values.clone();
                w[index] += delta;
                let mut l = layer.clone();
                l.weight = burn::module::Param::from_tensor(tensor(&w, w_shape, &device));
                eval(&l, &x_values)
            };
            let numeric = (with(eps) - with(-eps)) / (2.0 * eps);
            check(numeric, grad_w[index], &format!("weight {index}"));
        }
        let a_values = values(layer.prelu.as_ref().unwrap().alpha.val());
        for index in 0..c_out {
            let with = |delta: f64| {
                let mut a = a_values.clone();
                a[index] += delta;
                let mut l = layer.clone();
                l.prelu.as_mut().unwrap().alpha =
                    burn::module::Param::from_tensor(tensor(&a, [c_out], &device));
                eval(&l, &x_values)
            };
            let numeric = (with(eps) - with(-eps)) / (2.0 * eps);
            check(numeric, grad_alpha[index], &format!("alpha {index}"));
        }
    }
}
