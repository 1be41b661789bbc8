//! Learning checks: the small network overfits 8 synthetic instances, and refinement lowers the
//! consistency loss while touching only the encoder.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use dualpose_geometry::rotation::{matrix_to_quat_wxyz, rot_x, rot_y};
use dualpose_geometry::spherical::bin_points;
use dualpose_model::config::DualPoseNetConfig;
use dualpose_model::loss::{Loss, PoseTargets, training_loss};
use dualpose_model::refine::{RefineConfig, refine_instance, refine_network};
use dualpose_model::{DualPoseNet, PoseInput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A box of random extents and pose, sampled on its surface and centred, with its maps and
/// targets, as the data pipeline would produce them.
struct Instance {
    dis: Vec<f32>,
    rgb: Vec<f32>,
    points: Vec<f32>,
    quaternion: [f32; 4],
    translation: [f32; 3],
    size: [f32; 3],
}

fn instance(rng: &mut ChaCha8Rng, n: usize, n_points: usize) -> Instance {
    let extents = [
        rng.random_range(0.3..1.0),
        rng.random_range(0.3..1.0),
        rng.random_range(0.3..1.0),
    ];
    let norm = (extents.iter().map(|e: &f64| e * e).sum::<f64>()).sqrt();
    let scale = rng.random_range(0.1..0.3);
    let size = extents.map(|e| scale * e / norm);
    let rotation = rot_y(rng.random_range(-3.0..3.0)) * rot_x(rng.random_range(-0.5..0.5));
    let mut points = Vec::new();
    let mut colours = Vec::new();
    for _ in 0..600 {
        let mut u = [
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
        ];
        let face = rng.random_range(0..3);
        u[face] = if rng.random_bool(0.5) { 0.5 } else { -0.5 };
        let local = dualpose_geometry::nalgebra::Vector3::new(
            u[0] * size[0],
            u[1] * size[1],
            u[2] * size[2],
        );
        let p = rotation * local;
        points.push([p.x, p.y, p.z]);
        colours.push([u[0] as f32, u[1] as f32, u[2] as f32]);
    }
    let centroid = points
        .iter()
        .fold([0.0; 3], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2]])
        .map(|v| v / points.len() as f64);
    let centred: Vec<[f32; 3]> = points
        .iter()
        .map(|p| {
            [
                (p[0] - centroid[0]) as f32,
                (p[1] - centroid[1]) as f32,
                (p[2] - centroid[2]) as f32,
            ]
        })
        .collect();
    let maps = bin_points(&centred, &colours, n);
    let q = matrix_to_quat_wxyz(&rotation.transpose());
    Instance {
        dis: maps.distance,
        rgb: maps.colour,
        points: centred.iter().take(n_points).flatten().copied().collect(),
        quaternion: q.map(|v| v as f32),
        translation: centroid.map(|c| -c as f32),
        size: size.map(|s| s as f32),
    }
}

fn batch(
    instances: &[Instance],
    n: usize,
    n_points: usize,
    device: &Device,
) -> (PoseInput, PoseTargets) {
    let b = instances.len();
    let cat =
        |f: &dyn Fn(&Instance) -> Vec<f32>| instances.iter().flat_map(f).collect::<Vec<f32>>();
    let dis = Tensor::<4>::from_data(
        TensorData::new(cat(&|i| i.dis.clone()), [b, n, n, 1]),
        device,
    );
    let rgb = Tensor::<4>::from_data(
        TensorData::new(cat(&|i| i.rgb.clone()), [b, n, n, 3]),
        device,
    );
    let points = Tensor::<3>::from_data(
        TensorData::new(cat(&|i| i.points.clone()), [b, n_points, 3]),
        device,
    );
    let targets = PoseTargets {
        quaternion: Tensor::from_data(
            TensorData::new(cat(&|i| i.quaternion.to_vec()), [b, 4]),
            device,
        ),
        translation: Tensor::from_data(
            TensorData::new(cat(&|i| i.translation.to_vec()), [b, 3]),
            device,
        ),
        size: Tensor::from_data(TensorData::new(cat(&|i| i.size.to_vec()), [b, 3]), device),
    };
    (PoseInput::from_batch_major(dis, rgb, points), targets)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

fn train(
    config: &DualPoseNetConfig,
    steps: usize,
    device: &Device,
) -> (DualPoseNet, Vec<Instance>, f32, f32) {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let data: Vec<Instance> = (0..8)
        .map(|_| instance(&mut rng, config.grid, config.n_points))
        .collect();
    let (input, targets) = batch(&data, config.grid, config.n_points, device);
    device.seed(3);
    let mut model = config.init(device).expect("model");
    let mut optimizer = AdamConfig::new().with_epsilon(1e-8).init();
    let mut first = f32::NAN;
    let mut last = f32::NAN;
    for step in 0..steps {
        let out = model.forward(input.clone());
        let loss = training_loss(&out, &targets, input.points.clone(), Loss::OFFICIAL, 10.0);
        let value = scalar(loss.total.clone());
        assert!(value.is_finite(), "step {step}: loss {value}");
        if step == 0 {
            first = value;
        }
        last = value;
        let grads = GradientsParams::from_grads(loss.total.backward(), &model);
        model = optimizer.step(1e-3, model, grads);
    }
    (model, data, first, last)
}

#[test]
fn small_network_overfits_eight_instances() {
    let device = Device::flex().autodiff();
    let config = DualPoseNetConfig::small();
    let (_, _, first, last) = train(&config, 400, &device);
    assert!(last * 10.0 <= first, "loss went from {first} to {last}");
}

fn params(module: &impl Module) -> Vec<f32> {
    let mut out = Vec::new();
    struct Collect<'a>(&'a mut Vec<f32>);
    impl burn::module::ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            self.0.extend(
                param
                    .val()
                    .into_data()
                    .try_to_vec_as::<f32>()
                    .unwrap_or_default(),
            );
        }
    }
    module.visit(&mut Collect(&mut out));
    out
}

#[test]
fn refinement_lowers_the_consistency_loss_and_only_moves_the_encoder() {
    let device = Device::flex().autodiff();
    let config = DualPoseNetConfig::small();
    let (model, data, _, _) = train(&config, 30, &device);
    let single = |k: usize| batch(&data[k..k + 1], config.grid, config.n_points, &device).0;
    let settings = RefineConfig {
        lr: 1e-4,
        epsilon: 0.0,
        max_iters: 8,
        loss: Loss::OFFICIAL,
        ..RefineConfig::default()
    };
    let (refined, network) = refine_network(&model, &single(0), &settings).expect("refine");
    assert!(
        refined.best_loss < refined.initial_loss,
        "{} -> {}",
        refined.initial_loss,
        refined.best_loss
    );
    assert_eq!(refined.steps, 8);
    assert_eq!(
        params(&network.explicit),
        params(&model.explicit),
        "explicit decoder frozen"
    );
    assert_eq!(
        params(network.implicit.as_ref().expect("implicit")),
        params(model.implicit.as_ref().expect("implicit"))
    );
    assert_ne!(
        params(&network.encoder),
        params(&model.encoder),
        "the encoder moved"
    );

    // Each instance starts from the trained weights: refining 0 then 1 equals refining 1 alone
    // (to threaded-reduction rounding), while refining 1 from the weights refined on 0, as a
    // refinement that did not restore them would, gives a clearly different result.
    let alone = refine_instance(&model, &single(1), &settings).expect("refine");
    let _ = refine_instance(&model, &single(0), &settings).expect("refine");
    let after = refine_instance(&model, &single(1), &settings).expect("refine");
    let not_restored = refine_instance(&network, &single(1), &settings).expect("refine");
    let gap = |a: &dualpose_model::refine::Refined, b: &dualpose_model::refine::Refined| {
        let fields = |r: &dualpose_model::refine::Refined| -> Vec<f32> {
            let mut v = r.quaternion.to_vec();
            v.extend(r.translation);
            v.extend(r.size);
            v.extend([r.initial_loss, r.best_loss]);
            v
        };
        fields(a)
            .iter()
            .zip(fields(b))
            .map(|(x, y)| (x - y).abs() / x.abs().max(1e-3))
            .fold(0.0f32, f32::max)
    };
    assert_eq!(alone.steps, after.steps);
    assert!(
        gap(&alone, &after) < 1e-4,
        "restored: {alone:?} vs {after:?}"
    );
    assert!(
        gap(&alone, &not_restored) > 1e-2,
        "not restored: {alone:?} vs {not_restored:?}"
    );

    // An epsilon above the initial loss takes no step.
    let lazy = refine_instance(
        &model,
        &single(1),
        &RefineConfig {
            epsilon: 1e3,
            ..settings
        },
    )
    .expect("refine");
    assert_eq!(lazy.steps, 0);
    assert_eq!(lazy.best_loss, lazy.initial_loss);
}

#[test]
fn outlier_filter_passes_and_pose_decoding() {
    use dualpose_model::infer::{
        InferConfig, decode, inliers, predict_instance, refine_prediction,
    };
    let device = Device::flex().autodiff();
    let config = DualPoseNetConfig::small();
    let (model, _, _, _) = train(&config, 400, &device);
    // A training instance, re-created with its points: the first instance of seed 5.
    let mut data_rng = ChaCha8Rng::seed_from_u64(5);
    let first = instance(&mut data_rng, config.grid, 600);
    let mut points: Vec<[f32; 3]> = first.points.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
    let mut colours: Vec<[f32; 3]> = vec![[0.0; 3]; points.len()];
    let object = points.len();
    // A small cluster of background points half a metre away (a few spherical cells).
    for k in 0..30 {
        let d = k as f32 * 0.002;
        points.push([0.35 + d, 0.3 - d, 0.25 + d]);
        colours.push([0.0; 3]);
    }
    // The filter between passes, under the true pose: the whole box stays (its canonical points lie
    // within 0.5 of the origin), the cluster half a metre away goes.
    let kept = inliers(
        &points,
        first.quaternion.map(f64::from),
        first.translation.map(f64::from),
        first.size.map(f64::from),
        [0.0; 3],
        0.6,
    );
    assert_eq!(kept, (0..object).collect::<Vec<_>>());

    // The passes with the trained network: a valid pose, deterministic for a given sampling seed.
    let settings = InferConfig::default();
    let run = |seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        predict_instance(
            &model, &config, &points, &colours, &settings, &mut rng, &device,
        )
        .expect("prediction")
    };
    let prediction = run(21);
    assert!(
        (1..=3).contains(&prediction.passes),
        "{} passes",
        prediction.passes
    );
    assert!(prediction.points_used <= points.len());
    let m = prediction.pose.to_matrix();
    assert_eq!(
        [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]],
        [0.0, 0.0, 0.0, 1.0]
    );
    assert!(
        prediction.pose.scale > 0.0 && (prediction.pose.rotation.determinant() - 1.0).abs() < 1e-6
    );
    let again = run(21);
    assert_eq!(
        (again.passes, again.points_used),
        (prediction.passes, prediction.points_used)
    );
    assert!((again.pose.to_matrix() - m).abs().max() < 1e-6);
    // One pass only: no filtering happens.
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let single = predict_instance(
        &model,
        &config,
        &points,
        &colours,
        &InferConfig {
            passes: 1,
            ..settings
        },
        &mut rng,
        &device,
    )
    .expect("prediction");
    assert_eq!((single.passes, single.points_used), (1, points.len()));

    // Refinement runs only when every pass ran (the official rule). A filter that keeps every
    // point: three passes, and refining keeps a valid pose and reports the losses.
    let refine_settings = RefineConfig {
        max_iters: 3,
        ..RefineConfig::default()
    };
    let with_radius = |radius: f64| {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let settings = InferConfig {
            filter_radius: radius,
            ..settings
        };
        predict_instance(
            &model, &config, &points, &colours, &settings, &mut rng, &device,
        )
        .expect("prediction")
    };
    let mut refined = with_radius(1e9);
    assert_eq!((refined.passes, refined.complete), (3, true));
    refine_prediction(&model, &mut refined, &refine_settings, &device).expect("refine");
    let (before, after, _) = refined.refinement.expect("refinement ran");
    assert!(after <= before);
    // A filter that keeps no point cuts pass 2 short: the result is pass 1's unrefined pose.
    let cut = with_radius(1e-9);
    assert_eq!((cut.passes, cut.complete), (1, false));
    let mut not_refined = cut.clone();
    refine_prediction(&model, &mut not_refined, &refine_settings, &device).expect("refine");
    assert!(not_refined.refinement.is_none());
    assert_eq!(not_refined.pose.to_matrix(), cut.pose.to_matrix());
    assert_eq!(not_refined.scales, cut.scales);

    // Too few points: the identity and unit scales, as the official code.
    let few = predict_instance(
        &model,
        &config,
        &points[..32],
        &colours[..32],
        &settings,
        &mut rng,
        &device,
    )
    .expect("prediction");
    assert_eq!(
        (few.passes, few.pose.to_matrix(), few.scales),
        (
            0,
            dualpose_geometry::nalgebra::Matrix4::identity(),
            [1.0; 3]
        )
    );

    // The implicit-decoder pose: aligning exact canonical coordinates to the points recovers the
    // pose that decoding the explicit targets gives.
    let centred: Vec<[f32; 3]> = points[..object].to_vec();
    let r = dualpose_geometry::rotation::quat_wxyz_to_matrix(first.quaternion.map(f64::from));
    let norm_s = first
        .size
        .iter()
        .map(|s| f64::from(*s).powi(2))
        .sum::<f64>()
        .sqrt();
    let canonical: Vec<[f32; 3]> = centred
        .iter()
        .map(|p| {
            let q =
                r * (dualpose_geometry::nalgebra::Vector3::new(
                    f64::from(p[0]),
                    f64::from(p[1]),
                    f64::from(p[2]),
                ) - dualpose_geometry::nalgebra::Vector3::new(
                    f64::from(first.translation[0]),
                    f64::from(first.translation[1]),
                    f64::from(first.translation[2]),
                )) / norm_s;
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect();
    let implicit_pose = dualpose_model::infer::pose_from_implicit(&canonical, &centred, [0.0; 3])
        .expect("alignment");

    // Decoding the GT targets gives back the GT pose in the OpenCV frame (x and y flipped).
    let (pose, scales) = decode(
        first.quaternion.map(f64::from),
        first.translation.map(f64::from),
        first.size.map(f64::from),
        [0.0; 3],
    );
    let norm = first
        .size
        .iter()
        .map(|s| f64::from(*s).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!((pose.scale - norm).abs() < 1e-6);
    assert!((scales.iter().map(|s| s * s).sum::<f64>() - 1.0).abs() < 1e-9);
    assert!((pose.translation.z - f64::from(first.translation[2])).abs() < 1e-6);
    assert!((pose.translation.x + f64::from(first.translation[0])).abs() < 1e-6);
    assert!((implicit_pose.scale - pose.scale).abs() < 1e-4 * pose.scale);
    assert!(
        dualpose_geometry::rotation::geodesic_angle(&implicit_pose.rotation, &pose.rotation)
            .to_degrees()
            < 0.01
    );
    assert!((implicit_pose.translation - pose.translation).norm() < 1e-5);
}

/// Two copies of the gradients of `module`'s float parameters (the models share parameter ids).
fn duplicate_grads(
    module: &impl Module,
    grads: &GradientsParams,
) -> (GradientsParams, GradientsParams) {
    struct Copy<'a> {
        grads: &'a GradientsParams,
        first: GradientsParams,
        second: GradientsParams,
    }
    impl burn::module::ModuleVisitor for Copy<'_> {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            if let Some(grad) = self.grads.get::<D>(param.id) {
                self.first.register(param.id, grad.clone());
                self.second.register(param.id, grad);
            }
        }
    }
    let mut copy = Copy {
        grads,
        first: GradientsParams::new(),
        second: GradientsParams::new(),
    };
    module.visit(&mut copy);
    assert_eq!(copy.first.len(), grads.len());
    (copy.first, copy.second)
}

#[test]
fn fused_adam_matches_burns_adam() {
    use dualpose_model::optim::{AdamForm, FusedAdam};
    let device = Device::flex().autodiff();
    let config = DualPoseNetConfig::small();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let data: Vec<Instance> = (0..4)
        .map(|_| instance(&mut rng, config.grid, config.n_points))
        .collect();
    let (input, targets) = batch(&data, config.grid, config.n_points, &device);
    device.seed(9);
    let start = config.init(&device).expect("model");
    let mut reference = start.clone();
    let mut fused_model = start;
    let mut burn_adam = AdamConfig::new().with_epsilon(1e-8).init();
    // Burn's Adam is PyTorch's form.
    let mut fused = FusedAdam::default().with_form(AdamForm::PyTorch);
    for _ in 0..3 {
        let loss = |m: &DualPoseNet| {
            let out = m.forward(input.clone());
            training_loss(&out, &targets, input.points.clone(), Loss::OFFICIAL, 10.0).total
        };
        // Both optimizers get the very same gradients: two backward passes of a multi-threaded
        // backend may differ in rounding, and Adam's first steps amplify that on parameters whose
        // gradient is pure rounding noise.
        let grads = GradientsParams::from_grads(loss(&reference).backward(), &reference);
        let (g_ref, g_fused) = duplicate_grads(&reference, &grads);
        reference = burn_adam.step(1e-3, reference, g_ref);
        fused_model = fused.step(1e-3, fused_model, g_fused).unwrap();
    }
    let (a, b) = (params(&reference), params(&fused_model));
    assert_eq!(a.len(), b.len());
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "max parameter difference {worst}");
    // The fused model still trains: its parameters are tracked leaves.
    let out = fused_model.forward(input.clone());
    let loss = training_loss(&out, &targets, input.points.clone(), Loss::OFFICIAL, 10.0).total;
    let grads = GradientsParams::from_grads(loss.backward(), &fused_model);
    assert!(!grads.is_empty());
}

/// The passes of several instances batched into one forward each equal the instances predicted
/// one by one with the same generators: poses, pass counts, kept points and canonical
/// coordinates, for instances of different sizes, one with too few points and one moved away
/// from the others.
#[test]
#[allow(deprecated)]
fn batched_passes_equal_one_instance_at_a_time() {
    for device in [Device::flex(), Device::ndarray()] {
        batched_passes_on(&device);
    }
}

fn batched_passes_on(device: &Device) {
    use dualpose_model::infer::{InferConfig, Observation, predict_instance, predict_instances};
    let device = device.clone();
    let config = DualPoseNetConfig::small();
    let model = config.init_seeded(4, &device).expect("network");
    let mut data_rng = ChaCha8Rng::seed_from_u64(9);
    type Cloud = (Vec<[f32; 3]>, Vec<[f32; 3]>);
    let objects: Vec<Cloud> = [600usize, 150, 20, 400]
        .iter()
        .enumerate()
        .map(|(k, &n)| {
            let first = instance(&mut data_rng, config.grid, n);
            let shift = k as f32 * 0.3;
            let points: Vec<[f32; 3]> = first
                .points
                .chunks(3)
                .map(|c| [c[0] + shift, c[1], c[2] + 0.8])
                .collect();
            let colours: Vec<[f32; 3]> = points.iter().map(|p| [p[0], 0.1, -0.2]).collect();
            (points, colours)
        })
        .collect();
    let observations: Vec<Observation<'_>> = objects
        .iter()
        .map(|(points, colours)| Observation {
            points,
            colours,
            object: None,
        })
        .collect();
    let generators =
        || -> Vec<ChaCha8Rng> { (0..4).map(|k| ChaCha8Rng::seed_from_u64(100 + k)).collect() };
    for radius in [0.6, 1e9] {
        let settings = InferConfig {
            filter_radius: radius,
            ..InferConfig::default()
        };
        let mut rngs = generators();
        let batched = predict_instances(
            &model,
            &config,
            &observations,
            &settings,
            &mut rngs,
            true,
            &device,
        )
        .expect("batched prediction");
        let mut rngs = generators();
        for ((o, rng), together) in observations.iter().zip(&mut rngs).zip(&batched) {
            let alone = predict_instance(
                &model, &config, o.points, o.colours, &settings, rng, &device,
            )
            .expect("prediction");
            assert_eq!(
                (alone.passes, alone.complete, alone.points_used),
                (together.passes, together.complete, together.points_used),
                "radius {radius}"
            );
            let gap = (alone.pose.to_matrix() - together.pose.to_matrix())
                .abs()
                .max();
            assert!(gap < 1e-5, "radius {radius}: poses differ by {gap}");
            match (&alone.canonical, &together.canonical) {
                (Some(a), Some(b)) => {
                    let gap = a
                        .iter()
                        .flatten()
                        .zip(b.iter().flatten())
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0f32, f32::max);
                    assert!(gap < 1e-5, "canonical coordinates differ by {gap}");
                }
                (None, None) => assert_eq!(alone.passes, 0),
                _ => panic!("one prediction has canonical coordinates, the other not"),
            }
            // The canonical coordinates are the full network's on the last pass's input.
            if let (Some(prepared), Some(canonical)) = (&alone.prepared, &alone.canonical) {
                let full = model
                    .forward(prepared.input.clone())
                    .canonical
                    .expect("decoder");
                let full = full.into_data().try_to_vec::<f32>().expect("f32");
                let gap = full
                    .iter()
                    .zip(canonical.iter().flatten())
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0f32, f32::max);
                assert!(
                    gap < 1e-5,
                    "canonical coordinates off the full forward by {gap}"
                );
            }
        }
        // The instance of 20 points had too few for a pass; the others ran.
        assert_eq!(batched[2].passes, 0);
        assert!(
            batched
                .iter()
                .enumerate()
                .all(|(k, p)| k == 2 || p.passes >= 1)
        );
        if radius > 1.0 {
            assert!(
                batched
                    .iter()
                    .enumerate()
                    .all(|(k, p)| k == 2 || p.complete)
            );
        }
    }
    // A generator per instance is required.
    let mut one = vec![ChaCha8Rng::seed_from_u64(0)];
    assert!(
        predict_instances(
            &model,
            &config,
            &observations,
            &InferConfig::default(),
            &mut one,
            false,
            &device
        )
        .is_err()
    );
}
