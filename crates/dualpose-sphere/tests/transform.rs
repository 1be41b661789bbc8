//! f32 tests of the Burn transforms on every compiled CPU backend.

mod common;

use common::*;
use dualpose_sphere::tables::DenseTables;
use dualpose_sphere::{SphereTransform, TransformKind};

const KINDS: [TransformKind; 2] = [TransformKind::Dense, TransformKind::Separated];

#[test]
fn synthesis_then_analysis_round_trips_in_f32() {
    for (backend, device) in cpu_devices() {
        for kind in KINDS {
            for n in [8, 16, 64] {
                let (batch, channels) = (2, 3);
                let k_count = (n / 2) * (n / 2);
                let transform = SphereTransform::new(n, kind, &device).unwrap();
                let coefficients = random_values(k_count * batch * channels, n as u64);
                let flat = tensor(&coefficients, [k_count, batch, channels], &device);
                let map = transform.synthesis(transform.from_flat(flat));
                assert_eq!(map.dims(), [n, n, batch, channels]);
                let back = values(transform.to_flat(transform.analysis(map)));
                let err = max_abs_diff(&back, &coefficients);
                assert!(err < 2e-5, "{backend} {kind} n = {n}: {err}");
            }
        }
    }
}

#[test]
fn burn_analysis_matches_the_f64_host_transform() {
    let (n, batch, channels) = (16, 2, 2);
    let host = DenseTables::new(n).unwrap();
    let maps: Vec<Vec<f64>> = (0..batch * channels)
        .map(|i| random_values(n * n, 100 + i as u64))
        .collect();
    let expected: Vec<Vec<f64>> = maps.iter().map(|m| host.analyse(m)).collect();
    let k_count = expected[0].len();
    for (backend, device) in cpu_devices() {
        for kind in KINDS {
            let transform = SphereTransform::new(n, kind, &device).unwrap();
            let x = tensor(
                &pack_maps(n, batch, channels, &maps),
                [n, n, batch, channels],
                &device,
            );
            let flat = values(transform.to_flat(transform.analysis(x))); // [K, B, C]
            for b in 0..batch {
                for c in 0..channels {
                    for k in 0..k_count {
                        let ours = flat[(k * batch + b) * channels + c];
                        let reference = expected[b * channels + c][k];
                        assert!(
                            (ours - reference).abs() < 1e-5,
                            "{backend} {kind}: k = {k}: {ours} vs {reference}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn separated_transform_equals_dense_transform_in_f32() {
    for (backend, device) in cpu_devices() {
        for n in [16, 32] {
            let dense = SphereTransform::new(n, TransformKind::Dense, &device).unwrap();
            let separated = SphereTransform::new(n, TransformKind::Separated, &device).unwrap();
            let x = tensor(&random_values(n * n * 3 * 2, 7), [n, n, 3, 2], &device);
            let a = values(dense.to_flat(dense.analysis(x.clone())));
            let b = values(separated.to_flat(separated.analysis(x)));
            assert!(max_abs_diff(&a, &b) < 1e-5, "{backend} analysis n = {n}");
            let k_count = (n / 2) * (n / 2);
            let flat = tensor(&random_values(k_count * 3 * 2, 8), [k_count, 3, 2], &device);
            let a = values(dense.synthesis(dense.from_flat(flat.clone())));
            let b = values(separated.synthesis(separated.from_flat(flat)));
            assert!(max_abs_diff(&a, &b) < 1e-4, "{backend} synthesis n = {n}");
        }
    }
}

#[test]
fn auto_resolves_by_grid_size_and_names_parse() {
    assert_eq!(TransformKind::Auto.resolve(64), TransformKind::Separated);
    assert_eq!(TransformKind::Auto.resolve(32), TransformKind::Separated);
    assert_eq!(TransformKind::Auto.resolve(16), TransformKind::Separated);
    assert_eq!(TransformKind::Auto.resolve(8), TransformKind::Separated);
    assert_eq!(TransformKind::Auto.resolve(4), TransformKind::Dense);
    assert_eq!(TransformKind::Dense.resolve(64), TransformKind::Dense);
    for kind in [
        TransformKind::Dense,
        TransformKind::Separated,
        TransformKind::Auto,
    ] {
        assert_eq!(kind.name().parse::<TransformKind>().unwrap(), kind);
    }
    let err = "fft".parse::<TransformKind>().unwrap_err();
    assert!(err.to_string().contains("`fft`"));
    assert!(SphereTransform::new(5, TransformKind::Dense, &cpu_device()).is_err());
}

/// The longitude step in column blocks equals the plain product, values and the input's
/// gradient, on both CPU backends, for widths that are blocked and one that is not.
#[test]
#[allow(deprecated)]
fn blocked_longitude_product_equals_the_plain_one() {
    use burn::prelude::{Device, Tensor};
    use burn::tensor::Distribution;
    use dualpose_sphere::transform::longitude_product;
    for device in [Device::flex(), Device::ndarray()] {
        let device = device.autodiff();
        device.seed(8);
        for width in [8192usize, 24_576, 4096 + 8] {
            let table = Tensor::<2>::random([63, 64], Distribution::Normal(0.0, 1.0), &device);
            let x = Tensor::<2>::random([64, width], Distribution::Normal(0.0, 1.0), &device)
                .require_grad();
            let weights = Tensor::<2>::random([63, width], Distribution::Normal(0.0, 1.0), &device);
            let plain = table.clone().matmul(x.clone());
            let blocked = longitude_product(&table, x.clone());
            let scale = plain.clone().abs().max().into_scalar::<f32>();
            let gap = (plain.clone() - blocked.clone())
                .abs()
                .max()
                .into_scalar::<f32>();
            assert!(
                gap <= 1e-5 * scale,
                "{device:?} width {width}: {gap} of {scale}"
            );
            let grad = |y: Tensor<2>| {
                let grads = (y * weights.clone()).sum().backward();
                x.grad(&grads).expect("input gradient")
            };
            let (g_plain, g_blocked) = (grad(plain), grad(blocked));
            let scale = g_plain.clone().abs().max().into_scalar::<f32>();
            let gap = (g_plain - g_blocked).abs().max().into_scalar::<f32>();
            assert!(
                gap <= 1e-5 * scale,
                "{device:?} width {width} gradient: {gap} of {scale}"
            );
        }
    }
}
