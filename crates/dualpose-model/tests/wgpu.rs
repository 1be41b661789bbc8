//! The small network on wgpu agrees with flex (needs a Vulkan driver: `--ignored`, run by CI on
//! Mesa lavapipe with `Device::wgpu(DeviceKind::Cpu)`).

#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn small_network_on_wgpu_matches_flex() {
    use burn::prelude::*;
    use burn::tensor::Distribution;
    use dualpose_model::loss::{LossKind, PoseTargets, training_loss};
    use dualpose_model::{DualPoseNetConfig, PoseInput};

    let flex = Device::flex();
    let wgpu = Device::wgpu(burn::tensor::DeviceKind::Cpu);
    let config = DualPoseNetConfig::small();
    flex.seed(4);
    let model = config.init(&flex).expect("model");
    let n = config.grid;
    let input = PoseInput {
        dis: Tensor::random([n, n, 2, 1], Distribution::Uniform(0.0, 0.2), &flex),
        rgb: Tensor::random([n, n, 2, 3], Distribution::Uniform(-0.5, 0.5), &flex),
        points: Tensor::random(
            [2, config.n_points, 3],
            Distribution::Uniform(-0.1, 0.1),
            &flex,
        ),
    };
    let reference = model.forward(input.clone());
    let gpu_model = model.clone().to_device(&wgpu);
    let moved = PoseInput {
        dis: input.dis.to_device(&wgpu),
        rgb: input.rgb.to_device(&wgpu),
        points: input.points.clone().to_device(&wgpu),
    };
    let out = gpu_model.forward(moved.clone());
    let diff =
        |a: Tensor<2>, b: Tensor<2>| (a - b.to_device(&flex)).abs().max().into_scalar::<f32>();
    assert!(diff(reference.quaternion, out.quaternion.clone()) < 1e-3);
    assert!(diff(reference.translation, out.translation.clone()) < 1e-3);
    assert!(diff(reference.feature, out.feature.clone()) < 1e-3);
    // A backward pass runs on wgpu too.
    let ad = wgpu.clone().autodiff();
    let trainable = config.init(&ad).expect("model on wgpu");
    let input_ad = PoseInput {
        dis: moved.dis.to_device(&ad),
        rgb: moved.rgb.to_device(&ad),
        points: moved.points.to_device(&ad),
    };
    let out = trainable.forward(input_ad.clone());
    let targets = PoseTargets {
        quaternion: out.quaternion.clone().detach(),
        translation: out.translation.clone().detach() + 0.01,
        size: out.size.clone().detach(),
    };
    let loss = training_loss(&out, &targets, input_ad.points, LossKind::Huber, 10.0);
    let grads = loss.total.backward();
    let g = trainable.encoder.stages[0]
        .p
        .as_ref()
        .expect("block")
        .weight
        .val()
        .grad(&grads)
        .expect("gradient");
    assert!(g.abs().sum().into_scalar::<f32>().is_finite());
}
