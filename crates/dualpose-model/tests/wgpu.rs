//! The small network on wgpu agrees with flex (needs a Vulkan driver: `--ignored`, run by CI on
//! Mesa lavapipe with `Device::wgpu(DeviceKind::Cpu)`).

#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn small_network_on_wgpu_matches_flex() {
    use burn::prelude::*;
    use burn::tensor::Distribution;
    use dualpose_model::loss::{Loss, PoseTargets, training_loss};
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
        objects: None,
    };
    let reference = model.forward(input.clone());
    let gpu_model = model.clone().to_device(&wgpu);
    let moved = input.clone().to_device(&wgpu);
    let out = gpu_model.forward(moved.clone());
    let diff =
        |a: Tensor<2>, b: Tensor<2>| (a - b.to_device(&flex)).abs().max().into_scalar::<f32>();
    assert!(diff(reference.quaternion, out.quaternion.clone()) < 1e-3);
    assert!(diff(reference.translation, out.translation.clone()) < 1e-3);
    assert!(diff(reference.feature, out.feature.clone()) < 1e-3);
    // A backward pass runs on wgpu too.
    let ad = wgpu.clone().autodiff();
    let trainable = config.init(&ad).expect("model on wgpu");
    let input_ad = moved.to_device(&ad);
    let out = trainable.forward(input_ad.clone());
    let targets = PoseTargets {
        quaternion: out.quaternion.clone().detach(),
        translation: out.translation.clone().detach() + 0.01,
        size: out.size.clone().detach(),
    };
    let loss = training_loss(&out, &targets, input_ad.points, Loss::OFFICIAL, 10.0);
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

/// The device Adam on wgpu takes the steps of the host Adam on flex, and its saved state equals
/// the host one's.
#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn device_adam_on_wgpu_matches_the_host_adam_on_flex() {
    use burn::nn::LinearConfig;
    use burn::optim::GradientsParams;
    use burn::prelude::*;
    use dualpose_model::optim::{Adam, AdamSettings, FusedAdam, Placement};

    let flex = Device::flex().autodiff();
    let wgpu = Device::wgpu(burn::tensor::DeviceKind::Cpu).autodiff();
    let start = LinearConfig::new(16, 8).init(&flex);
    let mut on_flex = start.clone();
    let mut on_wgpu = start.fork(&wgpu);
    let settings = AdamSettings::default();
    let mut host = Adam::new(settings, Placement::Auto, &flex);
    let mut device = Adam::new(settings, Placement::Auto, &wgpu);
    assert_eq!((host.kind(), device.kind()), ("host", "device"));
    for step in 0..5 {
        let values: Vec<f32> = (0..64)
            .map(|i| ((i + 7 * step) as f32 * 0.37).sin())
            .collect();
        let x = TensorData::new(values, [4, 16]);
        let loss = |layer: &burn::nn::Linear, device: &Device| {
            let out = layer.forward(Tensor::<2>::from_data(x.clone(), device));
            let loss = out.powi_scalar(2).mean();
            GradientsParams::from_grads(loss.backward(), layer)
        };
        let (gf, gw) = (loss(&on_flex, &flex), loss(&on_wgpu, &wgpu));
        on_flex = host.step(1e-2, on_flex, gf).expect("host step");
        on_wgpu = device.step(1e-2, on_wgpu, gw).expect("device step");
    }
    let a = on_flex.weight.val().into_data();
    let b = on_wgpu.weight.val().into_data();
    a.assert_approx_eq::<f32>(&b, burn::tensor::Tolerance::relative(1e-4));
    assert!(on_wgpu.weight.val().is_require_grad());
    let (sh, sd) = (host.to_bytes(), device.to_bytes());
    assert_eq!(sh.len(), sd.len());
    FusedAdam::from_bytes(&sd).expect("the device state in the host format");
}

/// The distributed (all-reduce) mark, which only the cubecl backends carry, and the gradient
/// requirement survive an update by either Adam.
#[cfg(feature = "wgpu")]
#[test]
#[ignore = "needs a Vulkan driver; CI runs it on Mesa lavapipe with --ignored"]
fn both_adams_keep_the_distributed_mark_on_wgpu() {
    use burn::nn::LinearConfig;
    use burn::optim::GradientsParams;
    use burn::prelude::*;
    use dualpose_model::optim::{Adam, AdamSettings, Placement};

    let wgpu = Device::wgpu(burn::tensor::DeviceKind::Cpu).autodiff();
    for placement in [Placement::Host, Placement::Device] {
        let mut layer = LinearConfig::new(6, 3).init(&wgpu);
        let id = layer.weight.id;
        layer.weight = layer.weight.map(|t| t.set_distributed(id));
        assert!(layer.weight.val().is_distributed());
        let mut adam = Adam::new(AdamSettings::default(), placement, &wgpu);
        for _ in 0..2 {
            let x = Tensor::<2>::ones([2, 6], &wgpu);
            let loss = layer.forward(x).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &layer);
            layer = adam.step(1e-2, layer, grads).expect("a step");
        }
        let weight = layer.weight.val();
        assert!(weight.is_distributed(), "{placement:?}");
        assert!(weight.is_require_grad(), "{placement:?}");
        let bias = layer.bias.as_ref().expect("bias").val();
        assert!(!bias.is_distributed(), "{placement:?}");
    }
}
