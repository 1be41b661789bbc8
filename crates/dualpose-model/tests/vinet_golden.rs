//! VI-Net against an independent float64 PyTorch implementation of the official layers
//! (`scripts/make_vinet_fixture.py`, `tests/fixtures/vinet/`): the input maps of the points,
//! the feature sphere, the bin logits, the viewpoint, in-plane and full rotations, the loss terms
//! and the updated running statistics in training mode (given bins, batch statistics); the
//! logits, bins and rotations in evaluation mode, and twelve weight gradients of the loss there.
//! Flex and ndarray run in the plain suite, wgpu (lavapipe in CI) with `--ignored`.

mod common;

use std::collections::BTreeMap;

use burn::module::Param;
use burn::prelude::*;
use common::{
    Golden, Values, assert_within_tolerance, assert_within_tolerance_by_mode, read_golden,
    relative_error, tensor, values,
};
use dualpose_model::vinet::loss::{VIEWPOINT_WEIGHT, VINetTargets, vinet_loss};
use dualpose_model::vinet::target::{RotationTarget, input_maps};
use dualpose_model::vinet::{VINet, VINetConfig, VINetInput, ViewpointBins};

/// Largest accepted `max |rust - golden| / max |golden|` per tensor: on flex for everything, on
/// every backend for the maps, evaluation mode and the gradients.
const TOLERANCE: f64 = 1e-4;

/// The same for training-mode outputs on ndarray and wgpu, whose float32 convolutions already
/// differ from the float64 reference by 1e-5 to 3e-5 at the feature sphere (flex: 2e-6): the
/// I-branch's batch normalisation over the fixture's 8 instances (ill-conditioned at random
/// weights, see the fixture script) amplifies that about tenfold in the in-plane rotation.
const LOOSE_TOLERANCE: f64 = 1e-3;

fn fixture(name: &str) -> std::path::PathBuf {
    common::fixture("vinet", name)
}

fn golden() -> Golden {
    read_golden(&fixture("golden.safetensors"))
}

fn config() -> VINetConfig {
    common::fixture_config("vinet")
}

fn network(device: &Device) -> VINet {
    common::with_fixture_weights("vinet", config().init(device).expect("model"))
}

/// The bins of a golden `[B, 2]` tensor (azimuth, colatitude).
fn bins(golden: &Values) -> Vec<ViewpointBins> {
    golden
        .1
        .chunks_exact(2)
        .map(|b| ViewpointBins {
            azimuth: b[0] as usize,
            colatitude: b[1] as usize,
        })
        .collect()
}

/// The maps of the fixture's points, as the Rust binning makes them: `[B, 1, n, n]`,
/// `[B, 3, n, n]`.
fn maps(golden: &Golden, n: usize) -> (Values, Values) {
    let (mut dis, mut rgb) = (Vec::new(), Vec::new());
    let mut batch = 0;
    while let Some(points) = golden.get(&format!("points.{batch}")) {
        let colours = &golden[&format!("colours.{batch}")];
        let triples = |v: &[f32]| -> Vec<[f32; 3]> {
            v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
        };
        let (d, c) = input_maps(&triples(&points.1), &triples(&colours.1), n);
        dis.extend(d);
        rgb.extend(c);
        batch += 1;
    }
    ((vec![batch, 1, n, n], dis), (vec![batch, 3, n, n], rgb))
}

/// Every comparison on `device`; returns the errors by name.
fn compare(device: &Device) -> BTreeMap<String, f64> {
    let golden = golden();
    let g = |name: &str| golden.get(name).unwrap_or_else(|| panic!("{name} missing"));
    let config = config();
    let mut errors = BTreeMap::new();
    let mut check = |name: &str, got: (Vec<usize>, Vec<f32>)| {
        errors.insert(name.to_string(), relative_error(name, &got, g(name)));
    };

    let (dis, rgb) = maps(&golden, config.grid);
    check("maps.dis", dis);
    check("maps.rgb", rgb);

    // Training mode on the autodiff device: batch statistics and the given bins.
    let autodiff = device.clone().autodiff();
    let model = network(&autodiff);
    let input = VINetInput {
        dis: tensor(g("maps.dis"), &autodiff),
        rgb: tensor(g("maps.rgb"), &autodiff),
    };
    config.check_input(&input).expect("input shapes");
    let features = model.backbone.forward(input.dis.clone(), input.rgb.clone());
    check("train.features", values(features));
    let model = network(&autodiff);
    let out = model.forward(input, Some(&bins(g("given.bins"))));
    check("train.azimuth_logits", values(out.azimuth_logits.clone()));
    check(
        "train.colatitude_logits",
        values(out.colatitude_logits.clone()),
    );
    check("train.viewpoint", values(out.viewpoint.clone()));
    check("train.in_plane", values(out.in_plane.clone()));
    check("train.rotation", values(out.rotation.clone()));

    let rotations = &g("target.rotation").1;
    let targets: Vec<RotationTarget> = bins(g("target.bins"))
        .into_iter()
        .enumerate()
        .map(|(i, bins)| RotationTarget {
            rotation: std::array::from_fn(|r| {
                std::array::from_fn(|c| f64::from(rotations[i * 9 + r * 3 + c]))
            }),
            bins,
        })
        .collect();
    let targets = VINetTargets::new(&targets, config.bins(), &autodiff);
    let losses = vinet_loss(&out, &targets, VIEWPOINT_WEIGHT);
    check("loss.total", values(losses.total.clone()));
    check("loss.azimuth", values(losses.azimuth));
    check("loss.colatitude", values(losses.colatitude));
    check("loss.rotation", values(losses.rotation));

    for (name, bn) in [
        (
            "backbone.distance.stem_norm.bn",
            &model.backbone.distance.stem_norm.bn,
        ),
        (
            "in_plane.hidden_norms.0.bn",
            &model.in_plane.hidden_norms[0].bn,
        ),
    ] {
        check(
            &format!("running.{name}.running_mean"),
            values(bn.running_mean.value_sync()),
        );
        check(
            &format!("running.{name}.running_var"),
            values(bn.running_var.value_sync()),
        );
    }

    // Evaluation mode: running statistics, the bins of the largest logits.
    let model = network(device);
    let input = VINetInput {
        dis: tensor(g("maps.dis"), device),
        rgb: tensor(g("maps.rgb"), device),
    };
    let out = model.forward(input, None);
    let predicted = out
        .bins
        .iter()
        .flat_map(|b| [b.azimuth as f32, b.colatitude as f32])
        .collect();
    check("eval.bins", (vec![out.bins.len(), 2], predicted));
    check("eval.azimuth_logits", values(out.azimuth_logits));
    check("eval.colatitude_logits", values(out.colatitude_logits));
    check("eval.rotation", values(out.rotation));

    // Weight gradients of the loss in evaluation mode (running statistics) in the given bins.
    let model = network(&autodiff).freeze().set_require_grad(true);
    let input = VINetInput {
        dis: tensor(g("maps.dis"), &autodiff),
        rgb: tensor(g("maps.rgb"), &autodiff),
    };
    let out = model.forward(input, Some(&bins(g("given.bins"))));
    let total = vinet_loss(&out, &targets, VIEWPOINT_WEIGHT).total;
    check("eval.loss", values(total.clone()));
    let grads = total.backward();
    let g4 = |p: &Param<Tensor<4>>| values(p.grad(&grads).expect("a gradient"));
    let g3 = |p: &Param<Tensor<3>>| values(p.grad(&grads).expect("a gradient"));
    let g2 = |p: &Param<Tensor<2>>| values(p.grad(&grads).expect("a gradient"));
    let g1 = |p: &Param<Tensor<1>>| values(p.grad(&grads).expect("a gradient"));
    let backbone = &model.backbone;
    let shortcut = backbone.colour.layers[1][0]
        .shortcut
        .as_ref()
        .expect("a projected shortcut");
    let output_bias = model.in_plane.output.bias.as_ref().expect("a bias");
    for (name, got) in [
        (
            "backbone.distance.stem.conv.weight",
            g4(&backbone.distance.stem.conv.weight),
        ),
        (
            "backbone.colour.layers.1.0.shortcut.conv.weight",
            g4(&shortcut.conv.weight),
        ),
        (
            "backbone.colour.layers.2.1.norm2.bn.gamma",
            g1(&backbone.colour.layers[2][1].norm2.bn.gamma),
        ),
        (
            "backbone.fuse_coarse.conv.conv.weight",
            g4(&backbone.fuse_coarse.conv.conv.weight),
        ),
        (
            "backbone.pyramid.output.norm.bn.beta",
            g1(&backbone.pyramid.output.norm.bn.beta),
        ),
        (
            "viewpoint.embed.1.weight",
            g4(&model.viewpoint.embed[1].weight),
        ),
        (
            "viewpoint.azimuth.output.weight",
            g3(&model.viewpoint.azimuth.output.weight),
        ),
        (
            "viewpoint.colatitude.hidden.0.weight",
            g3(&model.viewpoint.colatitude.hidden[0].weight),
        ),
        (
            "in_plane.convs.0.weight",
            g4(&model.in_plane.convs[0].weight),
        ),
        (
            "in_plane.convs.4.weight",
            g4(&model.in_plane.convs[4].weight),
        ),
        (
            "in_plane.hidden.1.weight",
            g2(&model.in_plane.hidden[1].weight),
        ),
        ("in_plane.output.bias", g1(output_bias)),
    ] {
        check(&format!("grad.{name}"), got);
    }
    errors
}

/// [`LOOSE_TOLERANCE`] for the training-mode outputs, [`TOLERANCE`] for the rest.
fn assert_backend_within_tolerance(backend: &str, errors: &BTreeMap<String, f64>) {
    assert_within_tolerance_by_mode(backend, errors, TOLERANCE, LOOSE_TOLERANCE);
}

#[test]
fn vinet_equals_the_independent_implementation_on_flex() {
    let errors = compare(&Device::flex());
    assert_eq!(errors.len(), 2 + 6 + 4 + 4 + 4 + 1 + 12, "comparisons");
    assert_within_tolerance("flex", &errors, TOLERANCE);
}

#[cfg(feature = "ndarray")]
#[test]
#[allow(deprecated)] // burn-ndarray is deprecated upstream; the project still ships it.
fn vinet_equals_the_independent_implementation_on_ndarray() {
    assert_backend_within_tolerance("ndarray", &compare(&Device::ndarray()));
}

#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn vinet_equals_the_independent_implementation_on_wgpu() {
    let device = Device::wgpu(burn::tensor::DeviceKind::Cpu);
    assert_backend_within_tolerance("wgpu", &compare(&device));
}

#[test]
fn the_comparison_fails_when_a_convention_is_broken() {
    // The maps with rows and columns swapped (azimuth read as colatitude) must be caught by the
    // feature sphere (training mode, as the golden one).
    let device = Device::flex().autodiff();
    let golden = golden();
    let dis: Tensor<4> = tensor(&golden["maps.dis"], &device);
    let rgb: Tensor<4> = tensor(&golden["maps.rgb"], &device);
    let features = |d: Tensor<4>, r: Tensor<4>| values(network(&device).backbone.forward(d, r));
    let want = &golden["train.features"];
    let intact = relative_error("intact", &features(dis.clone(), rgb.clone()), want);
    assert!(intact <= TOLERANCE, "intact: {intact:.2e}");
    let swapped = relative_error(
        "swapped",
        &features(dis.swap_dims(2, 3), rgb.swap_dims(2, 3)),
        want,
    );
    assert!(swapped > 100.0 * TOLERANCE, "swapped axes: {swapped:.2e}");
}
