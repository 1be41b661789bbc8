//! The two Adam implementations against each other and against Burn's own module optimiser.

use burn::module::{Module, Param, ParamId};
use burn::nn::{Linear, LinearConfig};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;

use super::*;

#[derive(Module, Debug)]
struct TwoLayers {
    a: Linear,
    b: Linear,
}

/// Deterministic values (the device RNG is shared by tests running at once).
fn values(n: usize, salt: f32) -> Vec<f32> {
    (0..n)
        .map(|i| (i as f32 * 0.731 + salt).sin() * 0.5)
        .collect()
}

fn linear(d_in: usize, d_out: usize, salt: f32, device: &Device) -> Linear {
    let mut layer = LinearConfig::new(d_in, d_out).init(device);
    let weight = TensorData::new(values(d_in * d_out, salt), [d_in, d_out]);
    let bias = TensorData::new(values(d_out, salt + 0.5), [d_out]);
    layer.weight = Param::from_tensor(Tensor::from_data(weight, device));
    layer.bias = Some(Param::from_tensor(Tensor::from_data(bias, device)));
    layer
}

fn network(device: &Device) -> TwoLayers {
    TwoLayers {
        a: linear(5, 4, 0.1, device),
        b: linear(4, 3, 0.7, device),
    }
}

/// Gradients of a fixed loss, scaled per step from tiny (where epsilon matters) to large.
fn gradients(model: &TwoLayers, step: usize, device: &Device) -> GradientsParams {
    let x = Tensor::<2>::from_data(TensorData::new(values(30, step as f32), [6, 5]), device);
    let scale = [1e-8, 1e-4, 1.0, 30.0, 1e-6, 0.2][step % 6];
    let loss = model
        .b
        .forward(model.a.forward(x).tanh())
        .powi_scalar(2)
        .mean()
        * scale;
    GradientsParams::from_grads(loss.backward(), model)
}

/// The moments of a saved state.
fn moments(adam: &Adam) -> std::collections::HashMap<ParamId, fused::Moments> {
    FusedAdam::from_bytes(&adam.to_bytes())
        .expect("state")
        .states
}

fn flat(model: &TwoLayers) -> Vec<f32> {
    let mut out = Vec::new();
    for p in [&model.a.weight, &model.b.weight] {
        out.extend(p.val().into_data().try_to_vec::<f32>().unwrap_or_default());
    }
    for p in [&model.a.bias, &model.b.bias].into_iter().flatten() {
        out.extend(p.val().into_data().try_to_vec::<f32>().unwrap_or_default());
    }
    out
}

fn max_relative(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(1e-30))
        .fold(0.0, f32::max)
}

/// Runs `steps` steps of `adam` from the seeded network and returns it.
fn run(adam: &mut Adam, steps: std::ops::Range<usize>, mut model: TwoLayers) -> TwoLayers {
    let device = model.a.weight.val().device();
    for step in steps {
        let grads = gradients(&model, step, &device);
        model = adam.step(1e-2, model, grads).expect("a step");
    }
    model
}

#[test]
fn host_and_device_adam_compute_the_same_update_in_both_forms() {
    let device = Device::flex().autodiff();
    for form in [AdamForm::TensorFlow, AdamForm::PyTorch] {
        let settings = AdamSettings {
            form,
            ..AdamSettings::default()
        };
        let mut host = Adam::new(settings, Placement::Host, &device);
        let mut on_device = Adam::new(settings, Placement::Device, &device);
        assert_eq!((host.kind(), on_device.kind()), ("host", "device"));
        // One starting network (so one set of parameter ids) for both.
        let start = network(&device);
        let a = run(&mut host, 0..6, start.clone());
        let b = run(&mut on_device, 0..6, start);
        assert!(max_relative(&flat(&a), &flat(&b)) < 1e-6, "{form:?}");
        assert_ne!(flat(&a), flat(&network(&device)), "the steps moved nothing");
        // Same moments and step counts, in the same saved format.
        let (ha, hb) = (moments(&host), moments(&on_device));
        assert_eq!(ha.len(), 4);
        for (id, m) in &ha {
            let d = &hb[id];
            assert_eq!(m.steps, d.steps);
            assert!(max_relative(&m.first, &d.first) < 1e-6);
            assert!(max_relative(&m.second, &d.second) < 1e-6);
        }
        // Parameters keep requiring gradients.
        assert!(b.a.weight.val().is_require_grad());
    }
}

#[test]
fn saved_state_moves_between_the_implementations() {
    let device = Device::flex().autodiff();
    let settings = AdamSettings::default();
    let mut straight = Adam::new(settings, Placement::Host, &device);
    let reference = run(&mut straight, 0..6, network(&device));
    for (first, second) in [
        (Placement::Host, Placement::Device),
        (Placement::Device, Placement::Host),
        (Placement::Device, Placement::Device),
    ] {
        let mut adam = Adam::new(settings, first, &device);
        let half = run(&mut adam, 0..3, network(&device));
        let bytes = adam.to_bytes();
        let mut resumed =
            Adam::from_bytes(&bytes, settings.form, second, &device).expect("restored");
        let done = run(&mut resumed, 3..6, half);
        assert!(
            max_relative(&flat(&done), &flat(&reference)) < 1e-6,
            "{first:?} -> {second:?}"
        );
    }
}

#[test]
fn the_rule_is_a_burn_optimizer_that_matches_the_driver() {
    let device = Device::flex().autodiff();
    let settings = AdamSettings::default();
    let mut burn_optimizer: ModuleOptimizer = DeviceAdamRule::new(settings).into();
    let mut model = network(&device);
    for step in 0..4 {
        let grads = gradients(&model, step, &device);
        model = burn_optimizer.step(1e-2, model, grads);
    }
    let mut driver = Adam::new(settings, Placement::Device, &device);
    let driven = run(&mut driver, 0..4, network(&device));
    assert_eq!(flat(&model), flat(&driven));
}

#[test]
fn restored_moments_of_another_length_are_an_error() {
    let device = Device::flex().autodiff();
    let settings = AdamSettings::default();
    let mut adam = Adam::new(settings, Placement::Device, &device);
    let model = run(&mut adam, 0..1, network(&device));
    // The same ids with other shapes: a network whose layers are wider.
    let mut wider = TwoLayers {
        a: linear(6, 4, 0.2, &device),
        b: linear(4, 3, 0.3, &device),
    };
    wider.a.weight = Param::initialized(model.a.weight.id, wider.a.weight.val());
    let mut restored =
        Adam::from_bytes(&adam.to_bytes(), settings.form, Placement::Device, &device)
            .expect("restored");
    let x = Tensor::<2>::ones([2, 6], &device);
    let loss = wider.b.forward(wider.a.forward(x)).sum();
    let grads = GradientsParams::from_grads(loss.backward(), &wider);
    let err = restored.step(1e-2, wider, grads).unwrap_err().to_string();
    assert!(err.contains("saved moments"), "{err}");
}

#[test]
fn cpu_backends_use_the_host_adam_under_auto() {
    let flex = Device::flex();
    assert!(is_host_device(&flex) && is_host_device(&flex.clone().autodiff()));
    assert!(!Placement::Auto.on_device(&flex.clone().autodiff()));
    assert!(Placement::Device.on_device(&flex));
    assert!(!Placement::Host.on_device(&flex));
}
