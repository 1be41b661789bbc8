//! The object input (`model.object_input`): two objects that look the same to the network (one
//! input, twice) but are different objects get their own sizes once it knows which is which;
//! without the input they cannot.

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use dualpose_model::config::{DualPoseNetConfig, ObjectInput};
use dualpose_model::loss::{Loss, PoseTargets, training_loss};
use dualpose_model::{ModelError, PoseInput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One look twice: the same maps and points for both instances, labelled `objects`. Drawn on
/// the host from a fixed seed (the backend's generator is shared by the tests running beside).
fn one_look_twice(config: &DualPoseNetConfig, objects: &[u8], device: &Device) -> PoseInput {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let n = config.grid;
    let mut draw = |count: usize, low: f32, high: f32| -> Vec<f32> {
        let one: Vec<f32> = (0..count).map(|_| rng.random_range(low..high)).collect();
        [one.clone(), one].concat()
    };
    let dis = draw(n * n, 0.0, 0.2);
    let rgb = draw(n * n * 3, -0.5, 0.5);
    let points = draw(config.n_points * 3, -0.1, 0.1);
    PoseInput::from_batch_major(
        Tensor::from_data(TensorData::new(dis, [2, n, n, 1]), device),
        Tensor::from_data(TensorData::new(rgb, [2, n, n, 3]), device),
        Tensor::from_data(TensorData::new(points, [2, config.n_points, 3]), device),
    )
    .with_objects(objects)
}

/// The two objects' sizes: a flat bowl and a tall can.
const SIZES: [[f32; 3]; 2] = [[0.118, 0.025, 0.118], [0.05, 0.09, 0.05]];

/// Trains `config` on the one look labelled objects 1 and 4 with the sizes [`SIZES`]; returns the
/// predicted sizes.
fn trained_sizes(config: &DualPoseNetConfig, steps: usize) -> Vec<[f32; 3]> {
    let device = Device::flex().autodiff();
    let input = one_look_twice(config, &[1, 4], &device);
    let targets = PoseTargets {
        quaternion: Tensor::from_data(
            TensorData::new(vec![1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], [2, 4]),
            &device,
        ),
        translation: Tensor::zeros([2, 3], &device),
        size: Tensor::from_data(TensorData::new(SIZES.concat(), [2, 3]), &device),
    };
    let mut model = config.init_seeded(3, &device).expect("model");
    let mut optimizer = AdamConfig::new().with_epsilon(1e-8).init();
    for _ in 0..steps {
        let out = model.forward(input.clone());
        let loss = training_loss(&out, &targets, input.points.clone(), Loss::l2(), 1.0);
        let grads = GradientsParams::from_grads(loss.total.backward(), &model);
        model = optimizer.step(1e-3, model, grads);
    }
    let size: Vec<f32> = model
        .forward(input)
        .size
        .into_data()
        .try_to_vec_as()
        .expect("sizes");
    size.chunks_exact(3).map(|s| [s[0], s[1], s[2]]).collect()
}

fn conditioned(input: ObjectInput) -> DualPoseNetConfig {
    DualPoseNetConfig::small()
        .with_object_input(input)
        .with_objects(6)
}

fn largest_error(sizes: &[[f32; 3]]) -> f32 {
    sizes
        .iter()
        .zip(SIZES)
        .flat_map(|(p, t)| p.iter().zip(t).map(|(a, b)| (a - b).abs()))
        .fold(0.0, f32::max)
}

#[test]
fn two_objects_of_one_look_get_their_own_sizes_with_an_object_input() {
    for input in [ObjectInput::Heads, ObjectInput::Embedding] {
        let sizes = trained_sizes(&conditioned(input), 150);
        let error = largest_error(&sizes);
        assert!(error < 0.01, "{input:?}: sizes {sizes:?}, error {error}");
    }
    // Without the input the two answers are one: the truth is out of reach by half the
    // difference of the sizes.
    let sizes = trained_sizes(&DualPoseNetConfig::small(), 150);
    assert_eq!(sizes[0], sizes[1]);
    assert!(largest_error(&sizes) > 0.015, "{sizes:?}");
}

#[test]
fn a_conditioned_network_refuses_inputs_without_or_beyond_its_objects() {
    let device = Device::flex();
    let config = conditioned(ObjectInput::Heads);
    let model = config.init(&device).expect("model");
    assert!(model.takes_objects());
    let good = one_look_twice(&config, &[0, 5], &device);
    assert_eq!(model.check_input(&config, &good), Ok(()));
    let beyond = one_look_twice(&config, &[0, 6], &device);
    assert!(matches!(
        model.check_input(&config, &beyond),
        Err(ModelError::Object(m)) if m.contains("6")
    ));
    let mut without = good;
    without.objects = None;
    assert!(matches!(
        model.check_input(&config, &without),
        Err(ModelError::Object(_))
    ));
    // A network without the input ignores the indices: the outputs are the ones without them.
    let plain = DualPoseNetConfig::small().init(&device).expect("model");
    let with = one_look_twice(&config, &[0, 5], &device);
    let mut bare = with.clone();
    bare.objects = None;
    let a: Vec<f32> = plain
        .forward(with)
        .size
        .into_data()
        .try_to_vec_as()
        .expect("f32");
    let b: Vec<f32> = plain
        .forward(bare)
        .size
        .into_data()
        .try_to_vec_as()
        .expect("f32");
    assert_eq!(a, b);
}

#[test]
fn a_configuration_without_the_object_fields_reads_as_no_object_input() {
    // A checkpoint's state.json written before the object input existed.
    let mut value = serde_json::to_value(DualPoseNetConfig::small()).expect("json");
    let fields = value.as_object_mut().expect("object");
    fields.remove("object_input");
    fields.remove("objects");
    let config = DualPoseNetConfig::from_saved(value).expect("old config");
    assert_eq!(config, DualPoseNetConfig::small());
    assert_eq!(config.object_input, ObjectInput::None);
}
