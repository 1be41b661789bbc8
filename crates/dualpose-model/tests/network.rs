//! DualPoseNet: sizes, parameter count, shapes and gradients, decoder identities, equivariance.

use burn::module::Module;
use burn::prelude::*;
use burn::tensor::Distribution;
use dualpose_model::config::{DualPoseNetConfig, EncoderVariant, FusionReduce};
use dualpose_model::loss::{Loss, PoseTargets, training_loss};
use dualpose_model::rotation::quaternion_to_matrix;
use dualpose_model::{ModelError, PoseInput};

fn device() -> Device {
    Device::flex()
}

fn random_input(config: &DualPoseNetConfig, batch: usize, device: &Device) -> PoseInput {
    let n = config.grid;
    PoseInput {
        dis: Tensor::random(
            [n, n, batch, config.p_channels],
            Distribution::Uniform(0.0, 0.2),
            device,
        ),
        rgb: Tensor::random(
            [n, n, batch, config.x_channels],
            Distribution::Uniform(-0.5, 0.5),
            device,
        ),
        points: Tensor::random(
            [batch, config.n_points, 3],
            Distribution::Uniform(-0.1, 0.1),
            device,
        ),
        objects: None,
    }
}

fn targets(batch: usize, device: &Device) -> PoseTargets {
    let q = Tensor::<2>::random([batch, 4], Distribution::Normal(0.0, 1.0), device);
    let norm = q.clone().powi_scalar(2).sum_dim(1).sqrt();
    PoseTargets {
        quaternion: q / norm,
        translation: Tensor::random([batch, 3], Distribution::Uniform(-0.02, 0.02), device),
        size: Tensor::random([batch, 3], Distribution::Uniform(0.05, 0.2), device),
    }
}

fn all_finite<const D: usize>(t: Tensor<D>) -> bool {
    t.into_data()
        .try_to_vec_as::<f32>()
        .map(|v| v.iter().all(|x| x.is_finite()))
        .unwrap_or(false)
}

#[test]
fn paper_configuration_has_the_published_parameter_count() {
    let config = DualPoseNetConfig::paper();
    let model = config.init(&device()).expect("paper model");
    assert_eq!(model.num_params(), 67_815_373);
    let spherical: usize = model
        .encoder
        .stages
        .iter()
        .map(|s| {
            s.p.as_ref().map_or(0, Module::num_params)
                + s.x.as_ref().map_or(0, Module::num_params)
                + s.fusion.as_ref().map_or(0, Module::num_params)
        })
        .sum();
    assert_eq!(spherical, 554_944);
}

#[test]
fn paper_and_small_forward_backward_are_finite_with_the_right_shapes() {
    let device = device().autodiff();
    for (config, batch) in [
        (DualPoseNetConfig::small(), 3),
        (DualPoseNetConfig::paper(), 1),
    ] {
        device.seed(1);
        let model = config.init(&device).expect("model");
        let input = random_input(&config, batch, &device);
        model.check_input(&config, &input).expect("valid input");
        let points = input.points.clone();
        let out = model.forward(input);
        assert_eq!(out.quaternion.dims(), [batch, 4]);
        assert_eq!(out.translation.dims(), [batch, 3]);
        assert_eq!(out.size.dims(), [batch, 3]);
        assert_eq!(out.feature.dims(), [batch, config.feature_dim()]);
        let canonical = out.canonical.clone().expect("implicit decoder");
        assert_eq!(canonical.dims(), [batch, config.n_points, 3]);
        let norms = out.quaternion.clone().powi_scalar(2).sum_dim(1).sqrt();
        let max_dev = (norms - 1.0).abs().max().into_scalar::<f32>();
        assert!(max_dev < 1e-5, "unit quaternions: {max_dev}");
        let loss = training_loss(&out, &targets(batch, &device), points, Loss::OFFICIAL, 10.0);
        assert!(all_finite(loss.total.clone()));
        let grads = loss.total.backward();
        let w = model.encoder.stages[0]
            .p
            .as_ref()
            .expect("stream block")
            .weight
            .val();
        let g = w.grad(&grads).expect("encoder gradient");
        assert!(
            all_finite(g.clone()) && g.abs().sum().into_scalar::<f32>() > 0.0,
            "grid {}",
            config.grid
        );
    }
}

#[test]
fn ablation_variants_build_and_run() {
    let device = device();
    for (encoder, reduce, implicit) in [
        (EncoderVariant::EarlyFusion, FusionReduce::Max, true),
        (EncoderVariant::LateFusion, FusionReduce::Avg, true),
        (EncoderVariant::TwoStream, FusionReduce::Cat, false),
    ] {
        let config = DualPoseNetConfig::small()
            .with_encoder(encoder)
            .with_reduce(reduce)
            .with_implicit(implicit);
        let model = config.init(&device).expect("variant");
        let out = model.forward(random_input(&config, 2, &device));
        assert_eq!(out.feature.dims(), [2, 64]);
        assert_eq!(out.canonical.is_some(), implicit);
        assert!(all_finite(out.quaternion));
    }
}

#[test]
fn hoisted_implicit_first_layer_equals_the_concatenated_form() {
    let device = device();
    let config = DualPoseNetConfig::small();
    let model = config.init(&device).expect("model");
    let decoder = model.implicit.as_ref().expect("implicit");
    let points = Tensor::<3>::random([3, 64, 3], Distribution::Uniform(-0.2, 0.2), &device);
    let f = Tensor::<2>::random([3, 64], Distribution::Uniform(-1.0, 1.0), &device);
    let fast = decoder.forward(points.clone(), f.clone(), None);
    let naive = decoder.forward_concatenated(points, f);
    let diff = (fast - naive).abs().max().into_scalar::<f32>();
    assert!(diff < 1e-5, "{diff}");
}

#[test]
fn quaternion_matrices_are_rotations_and_match_the_reference_formula() {
    let device = device();
    let q = Tensor::<2>::random([16, 4], Distribution::Normal(0.0, 1.0), &device);
    let r = quaternion_to_matrix(q.clone());
    let identity =
        r.clone().matmul(r.clone().swap_dims(1, 2)) - Tensor::<2>::eye(3, &device).unsqueeze::<3>();
    assert!(identity.abs().max().into_scalar::<f32>() < 1e-5);
    let qs = q.into_data().try_to_vec_as::<f64>().expect("q");
    let rs = r.into_data().try_to_vec_as::<f64>().expect("r");
    for b in 0..16 {
        let m = dualpose_geometry_free_quat2mat([
            qs[4 * b],
            qs[4 * b + 1],
            qs[4 * b + 2],
            qs[4 * b + 3],
        ]);
        for k in 0..9 {
            assert!((m[k] - rs[9 * b + k]).abs() < 1e-5);
        }
    }
}

/// The transforms3d formula, written out independently of the crate.
fn dualpose_geometry_free_quat2mat([w, x, y, z]: [f64; 4]) -> [f64; 9] {
    let s = 2.0 / (w * w + x * x + y * y + z * z);
    [
        1.0 - s * (y * y + z * z),
        s * (x * y - w * z),
        s * (x * z + w * y),
        s * (x * y + w * z),
        1.0 - s * (x * x + z * z),
        s * (y * z - w * x),
        s * (x * z - w * y),
        s * (y * z + w * x),
        1.0 - s * (x * x + y * y),
    ]
}

#[test]
fn encoder_maps_are_equivariant_to_longitude_rolls() {
    let device = device();
    let config = DualPoseNetConfig::small();
    let model = config.init(&device).expect("model");
    let input = random_input(&config, 2, &device);
    // Three poolings (32 -> 4): a roll by 8 at the input is a roll by 8, 4, 2... at each tap.
    let shift = 8usize;
    let rolled = PoseInput {
        dis: input.dis.clone().roll_dim(shift as i64, 0),
        rgb: input.rgb.clone().roll_dim(shift as i64, 0),
        points: input.points.clone(),
        objects: None,
    };
    let taps = model.encoder.spherical_features(input.dis, input.rgb);
    let rolled_taps = model.encoder.spherical_features(rolled.dis, rolled.rgb);
    for (tap, rolled_tap) in taps.into_iter().zip(rolled_taps) {
        let g = tap.dims()[0];
        let expected = tap.roll_dim((shift * g / config.grid) as i64, 0);
        let scale = expected.clone().abs().max().into_scalar::<f32>();
        let diff = (expected - rolled_tap).abs().max().into_scalar::<f32>();
        assert!(
            diff <= 1e-4 * scale.max(1e-6),
            "grid {g}: {diff} (scale {scale})"
        );
    }
}

#[test]
fn invalid_configurations_name_the_field() {
    let device = device();
    let cases = [
        (DualPoseNetConfig::small().with_pool(vec![true; 3]), "pool"),
        (DualPoseNetConfig::small().with_fusion(vec![]), "fusion"),
        (DualPoseNetConfig::small().with_fusion(vec![9]), "fusion"),
        (DualPoseNetConfig::small().with_grid(16), "grid"),
        (DualPoseNetConfig::small().with_enc_fc(vec![]), "enc_fc"),
    ];
    for (config, field) in cases {
        match config.init(&device) {
            Err(ModelError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!(
                "{field}: expected an invalid-config error, got {:?}",
                other.map(|_| ())
            ),
        }
    }
    let config = DualPoseNetConfig::small();
    let model = config.init(&device).expect("model");
    let mut input = random_input(&config, 1, &device);
    input.rgb = Tensor::zeros([32, 32, 1, 4], &device);
    assert!(matches!(
        model.check_input(&config, &input),
        Err(ModelError::Shape(_))
    ));
}

#[test]
fn matrix_to_quaternion_follows_the_target_convention_and_inverts_quat2mat() {
    use dualpose_geometry::rotation::{matrix_to_quat_wxyz, rot_x, rot_y, rot_z};
    use dualpose_model::rotation::matrix_to_quaternion;
    use rand::{Rng, SeedableRng};
    let device = device();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut rotations: Vec<dualpose_geometry::nalgebra::Matrix3<f64>> = (0..200)
        .map(|_| {
            rot_z(rng.random_range(-3.1..3.1))
                * rot_y(rng.random_range(-3.1..3.1))
                * rot_x(rng.random_range(-3.1..3.1))
        })
        .collect();
    // Every branch: trace > 0, and 180-degree turns about x, y and z (largest diagonal entry).
    rotations.extend([rot_x(3.1), rot_y(3.1), rot_z(3.1)]);
    let flat: Vec<f32> = rotations
        .iter()
        .flat_map(|r| r.transpose().iter().map(|&v| v as f32).collect::<Vec<_>>())
        .collect();
    let n = rotations.len();
    let r = Tensor::<3>::from_data(TensorData::new(flat, [n, 3, 3]), &device);
    let q = matrix_to_quaternion(r.clone())
        .into_data()
        .try_to_vec_as::<f64>()
        .expect("q");
    for (b, rotation) in rotations.iter().enumerate() {
        let expected = matrix_to_quat_wxyz(rotation);
        for k in 0..4 {
            assert!(
                (q[4 * b + k] - expected[k]).abs() < 1e-4,
                "matrix {b}: {:?} vs {expected:?}",
                &q[4 * b..4 * b + 4]
            );
        }
    }
    let back = quaternion_to_matrix(matrix_to_quaternion(r.clone()));
    assert!((back - r).abs().max().into_scalar::<f32>() < 1e-4);
    // Gradients are finite in every branch.
    let ad = device.autodiff();
    let r_ad = Tensor::<3>::from_data(
        TensorData::new(
            vec![1.0f32, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0],
            [1, 3, 3],
        ),
        &ad,
    )
    .require_grad();
    let grads = matrix_to_quaternion(r_ad.clone()).sum().backward();
    assert!(all_finite(r_ad.grad(&grads).expect("gradient")));
}

/// The batch-1 aggregation FC split over threads equals the plain `Linear` on both CPU
/// backends, with and without bias, and leaves batches and autodiff inputs to the plain path.
#[test]
#[allow(deprecated)]
fn split_matrix_vector_product_equals_the_plain_linear() {
    use burn::nn::LinearConfig;
    use dualpose_model::encoder::{fully_connected, matvec_threads};
    // The split path is the one tested (on a machine with one core there is nothing to split).
    let cores = rayon::current_num_threads();
    for device in [Device::flex(), Device::ndarray()] {
        let row = Tensor::<2>::zeros([1, 20_000], &device);
        assert_eq!(matvec_threads(&row) >= 2, cores >= 2, "{device:?}");
        assert_eq!(matvec_threads(&Tensor::<2>::zeros([3, 20_000], &device)), 1);
        let tracked = Tensor::<2>::zeros([1, 20_000], &device.clone().autodiff());
        assert_eq!(matvec_threads(&tracked), 1);
        device.seed(3);
        for bias in [true, false] {
            let fc = LinearConfig::new(20_000, 96).with_bias(bias).init(&device);
            for rows in [1, 3] {
                let x =
                    Tensor::<2>::random([rows, 20_000], Distribution::Normal(0.0, 1.0), &device);
                let plain = fc.forward(x.clone());
                let split = fully_connected(&fc, x);
                let scale = plain.clone().abs().max().into_scalar::<f32>();
                let gap = (plain - split).abs().max().into_scalar::<f32>();
                assert!(
                    gap <= 1e-5 * scale,
                    "{device:?} bias {bias} rows {rows}: {gap} of {scale}"
                );
            }
        }
    }
}
