//! The small network against an independent float64 implementation (JAX, written from the
//! official code and the spec: `scripts/make_golden_fixture.py`): every spherical block's
//! output, the outputs, the training, L2 and refinement losses, and the weight gradients of the
//! first SCONV, a fusion layer, `flatten_conv3` and the implicit decoder's first layer, on the
//! perturbed weights and fixed inputs of `tests/fixtures/golden/`. Flex and ndarray run in the
//! plain suite, wgpu (lavapipe in CI) with `--ignored`.

mod common;

use std::collections::BTreeMap;

use burn::module::Param;
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use common::{Golden, fixture as fixture_in, read_golden, relative_error, tensor, values};
use dualpose_model::loss::{Loss, PoseTargets, consistency_loss, training_loss};
use dualpose_model::{DualPoseNet, DualPoseNetConfig, PoseInput};
use dualpose_sphere::layout;

/// Largest accepted `max |rust - golden| / max |golden|` per tensor.
const TOLERANCE: f64 = 1e-4;

fn fixture(name: &str) -> std::path::PathBuf {
    fixture_in("golden", name)
}

/// The golden tensors: name -> (shape, values).
fn golden() -> Golden {
    read_golden(&fixture("small_golden.safetensors"))
}

fn network(device: &Device) -> DualPoseNet {
    let text = std::fs::read_to_string(fixture("small_config.json")).expect("config");
    // Saved before the object input existed: read as a saved configuration.
    let value: serde_json::Value = serde_json::from_str(&text).expect("config JSON");
    let config = DualPoseNetConfig::from_saved(value).expect("config");
    let mut model = config.init(device).expect("model");
    model
        .load_from(&mut SafetensorsStore::from_file(fixture(
            "small_weights.safetensors",
        )))
        .expect("the fixture weights");
    model
}

/// Every comparison of the golden test on `device`; returns the errors by name.
fn compare(device: &Device) -> BTreeMap<String, f64> {
    let golden = golden();
    let g = |name: &str| golden.get(name).unwrap_or_else(|| panic!("{name} missing"));
    let autodiff = device.clone().autodiff();
    let model = network(&autodiff);
    let input = PoseInput::from_batch_major(
        tensor(g("input.dis"), &autodiff),
        tensor(g("input.rgb"), &autodiff),
        tensor(g("input.points"), &autodiff),
    );
    let mut errors = BTreeMap::new();
    let mut check = |name: String, got: (Vec<usize>, Vec<f32>)| {
        let error = relative_error(&name, &got, g(&name));
        errors.insert(name, error);
    };

    // Every spherical block's output, [B, lon, colat, C] as the official layout.
    let stages = model
        .encoder
        .stage_maps(input.dis.clone(), input.rgb.clone());
    let mut maps = 0;
    for (index, stage) in stages.into_iter().enumerate() {
        for (block, map) in [("p", stage.p), ("x", stage.x), ("fusion", stage.fusion)] {
            if let Some(map) = map {
                check(
                    format!("map.{index}.{block}"),
                    values(layout::to_batch_major(map)),
                );
                maps += 1;
            }
        }
    }
    assert_eq!(maps, 13, "5 blocks per stream and 3 fusions");

    let out = model.forward(input.clone());
    check("output.feature".into(), values(out.feature.clone()));
    check("output.quaternion".into(), values(out.quaternion.clone()));
    check("output.translation".into(), values(out.translation.clone()));
    check("output.size".into(), values(out.size.clone()));
    let canonical = out.canonical.clone().expect("implicit decoder");
    check("output.canonical".into(), values(canonical));

    let targets = PoseTargets {
        quaternion: tensor(g("target.quaternion"), &autodiff),
        translation: tensor(g("target.translation"), &autodiff),
        size: tensor(g("target.size"), &autodiff),
    };
    for (label, kind) in [("huber", Loss::OFFICIAL), ("l2", Loss::l2())] {
        let terms = training_loss(&out, &targets, input.points.clone(), kind, 10.0);
        let consistency =
            consistency_loss(&out, input.points.clone(), kind).expect("implicit decoder");
        check(format!("loss.{label}.total"), values(terms.total.clone()));
        check(format!("loss.{label}.explicit"), values(terms.explicit));
        check(format!("loss.{label}.implicit"), values(terms.implicit));
        check(format!("loss.{label}.consistency"), values(consistency));
    }

    // Weight gradients of the Huber training loss.
    let loss = training_loss(&out, &targets, input.points.clone(), Loss::OFFICIAL, 10.0).total;
    let grads = loss.backward();
    let grad = |p: &Param<Tensor<3>>| values(p.grad(&grads).expect("a gradient"));
    let grad2 = |p: &Param<Tensor<2>>| values(p.grad(&grads).expect("a gradient"));
    let grad1 = |p: &Param<Tensor<1>>| values(p.grad(&grads).expect("a gradient"));
    let first = model.encoder.stages[0].p.as_ref().expect("stage 0 P block");
    let fusion = model.encoder.stages[3]
        .fusion
        .as_ref()
        .expect("stage 3 fusion");
    let implicit = model.implicit.as_ref().expect("implicit decoder");
    let prelu = |c: &dualpose_sphere::SphericalConv| c.prelu.as_ref().expect("PReLU").alpha.clone();
    let feature_bias = implicit.first_feature.bias.as_ref().expect("bias");
    for (name, got) in [
        ("encoder.stages.0.p.weight", grad(&first.weight)),
        ("encoder.stages.0.p.bias", grad1(&first.bias)),
        ("encoder.stages.0.p.prelu.alpha", grad1(&prelu(first))),
        ("encoder.stages.3.fusion.weight", grad(&fusion.weight)),
        ("encoder.stages.3.fusion.prelu.alpha", grad1(&prelu(fusion))),
        (
            "encoder.aggregation.0.weight",
            grad2(&model.encoder.aggregation[0].weight),
        ),
        (
            "implicit.first_point.weight",
            grad2(&implicit.first_point.weight),
        ),
        (
            "implicit.first_feature.weight",
            grad2(&implicit.first_feature.weight),
        ),
        ("implicit.first_feature.bias", grad1(feature_bias)),
    ] {
        check(format!("grad.{name}"), got);
    }
    errors
}

fn assert_within_tolerance(backend: &str, errors: &BTreeMap<String, f64>) {
    common::assert_within_tolerance(backend, errors, TOLERANCE);
}

#[test]
fn small_network_equals_the_independent_implementation_on_flex() {
    let errors = compare(&Device::flex());
    assert!(
        errors.len() >= 13 + 5 + 8 + 9,
        "{} comparisons",
        errors.len()
    );
    assert_within_tolerance("flex", &errors);
}

#[cfg(feature = "ndarray")]
#[test]
#[allow(deprecated)] // burn-ndarray is deprecated upstream; the project still ships it.
fn small_network_equals_the_independent_implementation_on_ndarray() {
    assert_within_tolerance("ndarray", &compare(&Device::ndarray()));
}

#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn small_network_equals_the_independent_implementation_on_wgpu() {
    let device = Device::wgpu(burn::tensor::DeviceKind::Cpu);
    assert_within_tolerance("wgpu", &compare(&device));
}

#[test]
fn the_comparison_fails_when_a_convention_is_broken() {
    // The stage-0 filter anchors in reverse order (a wrong degree ordering of the spectral
    // filter) must be caught by the maps.
    let device = Device::flex();
    let golden = golden();
    let model = network(&device);
    let input = PoseInput::from_batch_major(
        tensor(&golden["input.dis"], &device),
        tensor(&golden["input.rgb"], &device),
        tensor(&golden["input.points"], &device),
    );
    let mut broken = model.clone();
    if let Some(block) = broken.encoder.stages[0].p.as_mut() {
        block.weight = Param::from_tensor(block.weight.val().flip([1]));
    }
    let map = |m: &DualPoseNet| {
        let stages = m.encoder.stage_maps(input.dis.clone(), input.rgb.clone());
        values(layout::to_batch_major(stages[0].p.clone().expect("map")))
    };
    let want = &golden["map.0.p"];
    assert!(relative_error("intact", &map(&model), want) <= TOLERANCE);
    let error = relative_error("broken", &map(&broken), want);
    assert!(error > 100.0 * TOLERANCE, "reversed anchors: {error:.2e}");
}
