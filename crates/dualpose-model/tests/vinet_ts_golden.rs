//! VI-Net's translation-and-size network against an independent PyTorch implementation of the
//! official PointNet++ layers (`scripts/make_vinet_ts_fixture.py`, `tests/fixtures/vinet-ts/`):
//! the neighbourhoods (farthest points, balls, three nearest and their weights), the per-point
//! features, translation, size, losses and running statistics in training mode, the outputs and
//! loss in evaluation mode, and eight weight gradients there. Flex and ndarray run in the plain
//! suite, wgpu with `--ignored`.

mod common;

use std::collections::BTreeMap;

use burn::module::Param;
use burn::prelude::*;
use common::{
    Golden, Values, assert_within_tolerance, read_golden, relative_error, tensor, values,
};
use dualpose_geometry::neighbourhood::farthest_points;
use dualpose_model::vinet::pointnet::{TsInput, TsNet, TsNetConfig, ts_loss};

/// Largest accepted `max |rust - golden| / max |golden|` per tensor (indices exactly), on every
/// backend.
const TOLERANCE: f64 = 1e-4;

fn fixture(name: &str) -> std::path::PathBuf {
    common::fixture("vinet-ts", name)
}

fn config() -> TsNetConfig {
    common::fixture_config("vinet-ts")
}

fn network(device: &Device) -> TsNet {
    common::with_fixture_weights("vinet-ts", config().init(device).expect("model"))
}

fn triples(v: &[f32]) -> Vec<[f32; 3]> {
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// Per instance, its triples.
type Triples = Vec<Vec<[f32; 3]>>;

/// The fixture's instances: points, colours, classes.
fn instances(golden: &Golden) -> (Triples, Triples, Vec<usize>) {
    let (mut points, mut colours) = (Vec::new(), Vec::new());
    while let Some(p) = golden.get(&format!("points.{}", points.len())) {
        colours.push(triples(&golden[&format!("colours.{}", points.len())].1));
        points.push(triples(&p.1));
    }
    let classes = golden["classes"].1.iter().map(|&c| c as usize).collect();
    (points, colours, classes)
}

/// Row indices over the batch as per-instance indices (`rows_per_instance` rows each).
fn local(rows: Tensor<1, Int>, shape: Vec<usize>, rows_per_instance: usize) -> Values {
    let flat: Vec<i64> = rows
        .into_data()
        .convert::<i64>()
        .try_to_vec::<i64>()
        .expect("indices");
    let per = shape.iter().skip(1).product::<usize>();
    let values = flat
        .iter()
        .enumerate()
        .map(|(i, &r)| (r as usize - (i / per) * rows_per_instance) as f32)
        .collect();
    (shape, values)
}

fn input(golden: &Golden, device: &Device) -> TsInput {
    let (points, colours, classes) = instances(golden);
    TsInput::new(&config(), &points, &colours, &classes, device).expect("input")
}

/// Every comparison on `device`; returns the errors by name.
fn compare(device: &Device) -> BTreeMap<String, f64> {
    let golden = read_golden(&fixture("golden.safetensors"));
    let g = |name: &str| golden.get(name).unwrap_or_else(|| panic!("{name} missing"));
    let config = config();
    let mut errors = BTreeMap::new();
    let mut check = |name: &str, got: Values| {
        errors.insert(name.to_string(), relative_error(name, &got, g(name)));
    };
    let (points, _, _) = instances(&golden);
    let n = points[0].len();
    let b = points.len();

    // The neighbourhoods.
    let centres: Vec<f32> = points
        .iter()
        .flat_map(|p| farthest_points(p, config.centres[0]))
        .map(|k| k as f32)
        .collect();
    check("plan.centres.0", (vec![b, config.centres[0]], centres));
    let plain = input(&golden, device);
    let [p0, p1, p2] = [config.centres[0], config.centres[1], config.centres[2]];
    let ball = |l: usize, s: usize, p: usize, below: usize| {
        let shape = vec![b, p, config.samples[s]];
        local(plain.groupings[l][s].rows.clone(), shape, below)
    };
    check("plan.ball.0.1", ball(0, 1, p0, n));
    check("plan.ball.2.0", ball(2, 0, p2, p1));
    let nn = local(plain.propagations[0].rows.clone(), vec![b, n, 3], p0);
    check("plan.nn.0", nn);
    let weights = values(plain.propagations[0].weights.clone().reshape([b, n, 3]));
    check("plan.weights.0", weights);

    // Training mode: batch statistics.
    let autodiff = device.clone().autodiff();
    let model = network(&autodiff);
    let x = input(&golden, &autodiff);
    check("train.features", values(model.point_features(&x)));
    let model = network(&autodiff);
    let out = model.forward(&x);
    check("train.translation", values(out.translation.clone()));
    check("train.size", values(out.size.clone()));
    let targets = |d: &Device| {
        (
            tensor::<2>(g("target.translation"), d),
            tensor::<2>(g("target.size"), d),
        )
    };
    let (t, s) = targets(&autodiff);
    let losses = ts_loss(&out, t, s);
    check("loss.total", values(losses.total));
    check("loss.translation", values(losses.translation));
    check("loss.size", values(losses.size));
    for (name, bn) in [
        (
            "abstraction.0.scales.1.layers.0.norm",
            &model.abstraction[0].scales[1].layers[0].norm.bn,
        ),
        (
            "propagation.0.mlp.layers.1.norm",
            &model.propagation[0].mlp.layers[1].norm.bn,
        ),
        ("size.norms.0", &model.size.norms[0].bn),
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

    // Evaluation mode (running statistics), and the weight gradients of its loss.
    let model = network(&autodiff).freeze().set_require_grad(true);
    let out = model.forward(&x);
    check("eval.translation", values(out.translation.clone()));
    check("eval.size", values(out.size.clone()));
    let (t, s) = targets(&autodiff);
    let total = ts_loss(&out, t, s).total;
    check("eval.loss", values(total.clone()));
    let grads = total.backward();
    let g2 = |p: &Param<Tensor<2>>| values(p.grad(&grads).expect("a gradient"));
    let g1 = |p: &Param<Tensor<1>>| values(p.grad(&grads).expect("a gradient"));
    let bias = model.translation.output.bias.as_ref().expect("a bias");
    for (name, got) in [
        (
            "abstraction.0.scales.0.layers.0.linear.weight",
            g2(&model.abstraction[0].scales[0].layers[0].linear.weight),
        ),
        (
            "abstraction.3.scales.1.layers.2.linear.weight",
            g2(&model.abstraction[3].scales[1].layers[2].linear.weight),
        ),
        (
            "propagation.0.mlp.layers.1.linear.weight",
            g2(&model.propagation[0].mlp.layers[1].linear.weight),
        ),
        (
            "propagation.3.mlp.layers.0.norm.bn.gamma",
            g1(&model.propagation[3].mlp.layers[0].norm.bn.gamma),
        ),
        (
            "translation.hidden.0.weight",
            g2(&model.translation.hidden[0].weight),
        ),
        ("translation.output.bias", g1(bias)),
        ("size.norms.1.bn.beta", g1(&model.size.norms[1].bn.beta)),
        ("size.output.weight", g2(&model.size.output.weight)),
    ] {
        check(&format!("grad.{name}"), got);
    }
    errors
}

#[test]
fn translation_and_size_equal_the_independent_implementation_on_flex() {
    let errors = compare(&Device::flex());
    assert_eq!(errors.len(), 5 + 6 + 6 + 3 + 8, "comparisons");
    assert_within_tolerance("flex", &errors, TOLERANCE);
}

#[cfg(feature = "ndarray")]
#[test]
#[allow(deprecated)] // burn-ndarray is deprecated upstream; the project still ships it.
fn translation_and_size_equal_the_independent_implementation_on_ndarray() {
    assert_within_tolerance("ndarray", &compare(&Device::ndarray()), TOLERANCE);
}

#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn translation_and_size_equal_the_independent_implementation_on_wgpu() {
    let device = Device::wgpu(burn::tensor::DeviceKind::Cpu);
    assert_within_tolerance("wgpu", &compare(&device), TOLERANCE);
}

#[test]
fn the_comparison_fails_when_the_feature_order_is_broken() {
    // Colours before points in the input features must be caught by the point features.
    let golden = read_golden(&fixture("golden.safetensors"));
    let device = Device::flex().autodiff();
    let mut x = input(&golden, &device);
    let want = &golden["train.features"];
    let intact = relative_error("intact", &values(network(&device).point_features(&x)), want);
    assert!(intact <= TOLERANCE, "intact: {intact:.2e}");
    let rows = x.features.dims()[0];
    x.features = Tensor::cat(
        vec![
            x.features.clone().narrow(1, 3, 3),
            x.features.clone().narrow(1, 0, 3),
        ],
        1,
    );
    assert_eq!(x.features.dims(), [rows, 6]);
    let swapped = relative_error(
        "swapped",
        &values(network(&device).point_features(&x)),
        want,
    );
    assert!(
        swapped > 100.0 * TOLERANCE,
        "swapped features: {swapped:.2e}"
    );
}
