//! The same layer gives the same output on every backend: flex, ndarray and, when built with the
//! `wgpu` feature and run with `--ignored` on a machine with a Vulkan driver (Mesa lavapipe in CI),
//! wgpu on `Device::wgpu(DeviceKind::Cpu)`.

mod common;

use burn::module::Module;
use burn::prelude::*;
use common::*;
use dualpose_sphere::{SphericalConvConfig, TransformKind, WeightedAveragePool};

/// Runs conv (PReLU) -> WAP -> conv on `device`, with weights copied from a reference layer made on
/// the first CPU backend. Returns the output values and the input gradient's values.
fn run_stack(device: &Device, kind: TransformKind) -> (Vec<f64>, Vec<f64>) {
    let reference = cpu_device();
    reference.seed(21);
    let n = 16;
    let first = SphericalConvConfig::new(n, 2, 4)
        .with_transform(kind)
        .init(&reference)
        .unwrap();
    let second = SphericalConvConfig::new(n / 2, 4, 3)
        .with_transform(kind)
        .with_prelu(false)
        .init(&reference)
        .unwrap();
    let autodiff = device.clone().autodiff();
    let first = first.to_device(&autodiff);
    let second = second.to_device(&autodiff);
    let pool = WeightedAveragePool::new(n, &autodiff).unwrap();
    let x = tensor(&random_values(n * n * 2 * 2, 22), [n, n, 2, 2], &autodiff).require_grad();
    let y = second.forward(pool.forward(first.forward(x.clone())));
    let loss = y.clone().powi_scalar(2).sum();
    let grads = loss.backward();
    let grad = values(x.grad(&grads).expect("input gradient"));
    (values(y), grad)
}

fn assert_close(name: &str, a: &[f64], b: &[f64]) {
    let err = max_abs_diff(a, b);
    let scale = max_abs(b).max(1.0);
    assert!(
        err < 1e-4 * scale,
        "{name}: max difference {err} on scale {scale}"
    );
}

#[test]
fn cpu_backends_agree() {
    let devices = cpu_devices();
    for kind in [TransformKind::Dense, TransformKind::Separated] {
        let (y0, g0) = run_stack(&devices[0].1, kind);
        for (name, device) in &devices[1..] {
            let (y, g) = run_stack(device, kind);
            assert_close(&format!("{name} {kind} output"), &y, &y0);
            assert_close(&format!("{name} {kind} gradient"), &g, &g0);
        }
    }
}

#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn wgpu_agrees_with_the_cpu_backends() {
    let wgpu = Device::wgpu(burn::tensor::DeviceKind::Cpu);
    for kind in [TransformKind::Dense, TransformKind::Separated] {
        let (y0, g0) = run_stack(&cpu_device(), kind);
        let (y, g) = run_stack(&wgpu, kind);
        assert_close(&format!("wgpu {kind} output"), &y, &y0);
        assert_close(&format!("wgpu {kind} gradient"), &g, &g0);
    }
}
