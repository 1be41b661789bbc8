//! Inference on one observed instance: the official 3-pass outlier-filtered procedure
//! (network-spec section 7), with optional refinement of the last pass (section 8).

use burn::prelude::*;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_geometry::rotation::quat_wxyz_to_matrix;
use dualpose_geometry::similarity::Similarity;
use dualpose_geometry::spherical::{SphericalMaps, bin_points};
use rand::Rng;
use rand::seq::index::sample;
use serde::{Deserialize, Serialize};

use crate::ModelError;
use crate::config::DualPoseNetConfig;
use crate::model::{DualPoseNet, PoseInput};
use crate::refine::{RefineConfig, refine_instance};

/// Settings of the outlier-filtered inference (also a configuration's `[infer]` section, every
/// key optional).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InferConfig {
    /// Maximum passes (1 disables the filtering).
    pub passes: usize,
    /// Points whose predicted canonical coordinates are farther than this from the origin are
    /// dropped before the next pass.
    pub filter_radius: f64,
    /// A pass needs more than this many points.
    pub min_points: usize,
}

impl Default for InferConfig {
    fn default() -> Self {
        Self {
            passes: 3,
            filter_radius: 0.6,
            min_points: 32,
        }
    }
}

/// The network input of one pass, kept for refinement.
#[derive(Debug, Clone)]
pub struct PreparedInstance {
    /// Batch-1 input on the inference device.
    pub input: PoseInput,
    /// Centroid of the pass's points (flipped frame, metres).
    pub centroid: [f64; 3],
    /// Number of points of the pass.
    pub points: usize,
}

/// The prediction for one instance.
#[derive(Debug, Clone)]
pub struct InstancePrediction {
    /// Pose in the OpenCV camera frame: `F * [[sigma R, t], [0, 0, 0, 1]]`; the identity when there
    /// were too few points.
    pub pose: Similarity,
    /// Unit-diagonal extents (`s / |s|`); (1, 1, 1) when there were too few points.
    pub scales: [f64; 3],
    /// Passes that ran (0 when there were too few points).
    pub passes: usize,
    /// Whether every configured pass ran (none was cut short for too few points): the official
    /// condition for refining.
    pub complete: bool,
    /// Points kept for the last pass.
    pub points_used: usize,
    /// The last pass's input (for refinement); `None` when no pass ran.
    pub prepared: Option<PreparedInstance>,
    /// The implicit decoder's canonical coordinates of the last pass's sampled points, when the
    /// network has the decoder.
    pub canonical: Option<Vec<[f32; 3]>>,
    /// The consistency loss before and after refinement, when refinement ran.
    pub refinement: Option<(f32, f32, usize)>,
    /// The pose feature f of the last pass, `[1, D]` on the inference device (what the second
    /// stage reads); `None` when no pass ran.
    pub feature: Option<Tensor<2>>,
}

fn host(t: Tensor<2>) -> Vec<f64> {
    t.into_data().try_to_vec_as::<f64>().unwrap_or_default()
}

/// The pose and extents in the OpenCV frame from a prediction relative to `centroid`
/// (network-spec section 4.5).
pub fn decode(
    quaternion: [f64; 4],
    translation: [f64; 3],
    size: [f64; 3],
    centroid: [f64; 3],
) -> (Similarity, [f64; 3]) {
    let camera_to_object = quat_wxyz_to_matrix(quaternion);
    let sigma = (size[0] * size[0] + size[1] * size[1] + size[2] * size[2])
        .sqrt()
        .max(1e-10);
    let flipped = Similarity {
        scale: sigma,
        rotation: camera_to_object.transpose(),
        translation: Vector3::new(
            translation[0] + centroid[0],
            translation[1] + centroid[1],
            translation[2] + centroid[2],
        ),
    };
    (flipped.flipped(), size.map(|s| s / sigma))
}

/// The spherical maps of one pass: `points` (flipped frame, metres) centred by their mean
/// (summed in f64, in order) and binned on the `grid` with their `colours`; returns the maps,
/// the centroid and the centred points. What a deployment computes before the network
/// (`docs/deployment.md`).
pub fn centred_maps(
    points: &[[f32; 3]],
    colours: &[[f32; 3]],
    grid: usize,
) -> (SphericalMaps, [f64; 3], Vec<[f32; 3]>) {
    let count = points.len().max(1) as f64;
    let centroid = points
        .iter()
        .fold([0.0f64; 3], |a, p| {
            [
                a[0] + f64::from(p[0]),
                a[1] + f64::from(p[1]),
                a[2] + f64::from(p[2]),
            ]
        })
        .map(|v| v / count);
    let centred: Vec<[f32; 3]> = points
        .iter()
        .map(|p| {
            [
                (f64::from(p[0]) - centroid[0]) as f32,
                (f64::from(p[1]) - centroid[1]) as f32,
                (f64::from(p[2]) - centroid[2]) as f32,
            ]
        })
        .collect();
    (bin_points(&centred, colours, grid), centroid, centred)
}

/// Builds the network input of `points`: maps of the centred points on the configured grid
/// ([`centred_maps`]) and `N` sampled points (without replacement when there are more than `N`),
/// with the object index `object` where known.
fn prepare<R: Rng>(
    config: &DualPoseNetConfig,
    points: &[[f32; 3]],
    colours: &[[f32; 3]],
    object: Option<u8>,
    rng: &mut R,
    device: &Device,
) -> (PoseInput, [f64; 3]) {
    let (maps, centroid, centred) = centred_maps(points, colours, config.grid);
    let n = config.n_points;
    let chosen: Vec<usize> = if centred.len() > n {
        sample(rng, centred.len(), n).into_vec()
    } else {
        (0..n).map(|_| rng.random_range(0..centred.len())).collect()
    };
    let sampled: Vec<f32> = chosen.iter().flat_map(|&i| centred[i]).collect();
    let g = config.grid;
    let input = PoseInput::from_batch_major(
        Tensor::from_data(TensorData::new(maps.distance, [1, g, g, 1]), device),
        Tensor::from_data(TensorData::new(maps.colour, [1, g, g, 3]), device),
        Tensor::from_data(TensorData::new(sampled, [1, n, 3]), device),
    );
    let input = match object {
        Some(o) => input.with_objects(&[o]),
        None => input,
    };
    (input, centroid)
}

/// One observed instance: points in the flipped camera frame (metres) with normalised colours.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Points, flipped camera frame, metres.
    pub points: &'a [[f32; 3]],
    /// One colour per point.
    pub colours: &'a [[f32; 3]],
    /// The object index (label value) from the segmentation, which a network with an object
    /// input needs; `None` where unknown.
    pub object: Option<u8>,
}

/// Runs the outlier-filtered inference on one instance: `points` in the flipped camera frame
/// (metres) with normalised `colours`. `model` may live on a plain or an autodiff device.
pub fn predict_instance<R: Rng>(
    model: &DualPoseNet,
    config: &DualPoseNetConfig,
    points: &[[f32; 3]],
    colours: &[[f32; 3]],
    settings: &InferConfig,
    rng: &mut R,
    device: &Device,
) -> Result<InstancePrediction, ModelError> {
    let observation = Observation {
        points,
        colours,
        object: None,
    };
    let mut predictions = predict_instances(
        model,
        config,
        &[observation],
        settings,
        std::slice::from_mut(rng),
        true,
        device,
    )?;
    predictions
        .pop()
        .ok_or_else(|| ModelError::Shape("no prediction for the instance".to_string()))
}

/// The outlier-filtered inference of several instances at once, each with its own sampling
/// generator (`rngs[i]` for `observations[i]`): pass k of every instance still running is one
/// batched forward of the encoder and the explicit decoder. The network has no batch coupling,
/// so this equals running [`predict_instance`] on each instance with its generator, up to float
/// rounding. With `canonical`, the implicit decoder then runs once on each instance's last pass
/// (one batched call) and fills [`InstancePrediction::canonical`].
pub fn predict_instances<R: Rng>(
    model: &DualPoseNet,
    config: &DualPoseNetConfig,
    observations: &[Observation<'_>],
    settings: &InferConfig,
    rngs: &mut [R],
    canonical: bool,
    device: &Device,
) -> Result<Vec<InstancePrediction>, ModelError> {
    check_observations(model, observations, rngs.len())?;
    let mut predictions: Vec<InstancePrediction> = observations
        .iter()
        .map(|o| InstancePrediction::before_passes(o.points.len()))
        .collect();
    let mut keep: Vec<Vec<usize>> = observations
        .iter()
        .map(|o| (0..o.points.len()).collect())
        .collect();
    // The feature f of each instance's last pass, `[1, D]`.
    let mut features: Vec<Option<Tensor<2>>> = vec![None; observations.len()];
    let passes = settings.passes.max(1);
    for pass in 1..=passes {
        let active: Vec<usize> = (0..observations.len())
            .filter(|&i| keep[i].len() > settings.min_points)
            .collect();
        if active.is_empty() {
            break;
        }
        let prepared: Vec<(PoseInput, [f64; 3])> = active
            .iter()
            .map(|&i| {
                let o = &observations[i];
                let points: Vec<[f32; 3]> = keep[i].iter().map(|&k| o.points[k]).collect();
                let colours: Vec<[f32; 3]> = keep[i].iter().map(|&k| o.colours[k]).collect();
                prepare(config, &points, &colours, o.object, &mut rngs[i], device)
            })
            .collect();
        let inputs: Vec<PoseInput> = prepared.iter().map(|(input, _)| input.clone()).collect();
        let outputs = PassOutputs::run(model, PoseInput::cat(inputs), active.len())?;
        for (j, (&i, (input, centroid))) in active.iter().zip(prepared).enumerate() {
            features[i] = Some(outputs.feature.clone().narrow(0, j, 1));
            let (q, t, s) = outputs.pose(j);
            let (pose, scales) = decode(q, t, s, centroid);
            predictions[i] = InstancePrediction {
                pose,
                scales,
                passes: pass,
                complete: pass == passes,
                points_used: keep[i].len(),
                prepared: Some(PreparedInstance {
                    input,
                    centroid,
                    points: keep[i].len(),
                }),
                ..InstancePrediction::before_passes(keep[i].len())
            };
            keep[i] = inliers(
                observations[i].points,
                q,
                t,
                s,
                centroid,
                settings.filter_radius,
            );
        }
    }
    for (prediction, feature) in predictions.iter_mut().zip(&features) {
        prediction.feature = feature.clone();
    }
    if canonical {
        last_pass_canonical(model, &mut predictions, features)?;
    }
    Ok(predictions)
}

/// Checks that there is one generator per observation and one colour per point, and that each
/// observation has the object index `model` reads, in its range.
fn check_observations(
    model: &DualPoseNet,
    observations: &[Observation<'_>],
    rngs: usize,
) -> Result<(), ModelError> {
    if rngs != observations.len() {
        return Err(ModelError::Shape(format!(
            "{} instances but {rngs} random generators",
            observations.len(),
        )));
    }
    for o in observations {
        if o.points.len() != o.colours.len() {
            return Err(ModelError::Shape(format!(
                "{} points but {} colours",
                o.points.len(),
                o.colours.len()
            )));
        }
        if model.takes_objects() {
            let Some(id) = o.object else {
                return Err(ModelError::Object(
                    "the network is conditioned on the object index and an instance has no label: give each instance its YCB-Video class index or LineMOD object id (dualpose infer --meta, the classes of Python's Predictor.predict)".into(),
                ));
            };
            model.check_object_index(i64::from(id))?;
        }
    }
    Ok(())
}

impl InstancePrediction {
    /// An instance of `points` points before any pass: the identity pose, unit scales.
    fn before_passes(points: usize) -> Self {
        Self {
            pose: Similarity::identity(),
            scales: [1.0; 3],
            passes: 0,
            complete: false,
            points_used: points,
            prepared: None,
            canonical: None,
            refinement: None,
            feature: None,
        }
    }
}

/// Runs the implicit decoder on the last pass of every instance that had one (one batched
/// call) and stores the canonical coordinates in the predictions.
fn last_pass_canonical(
    model: &DualPoseNet,
    predictions: &mut [InstancePrediction],
    features: Vec<Option<Tensor<2>>>,
) -> Result<(), ModelError> {
    let mut ran = Vec::new();
    let mut inputs = Vec::new();
    let mut chosen = Vec::new();
    for (i, feature) in features.into_iter().enumerate() {
        if let (Some(f), Some(prepared)) = (feature, &predictions[i].prepared) {
            ran.push(i);
            inputs.push(prepared.input.clone());
            chosen.push(f);
        }
    }
    if ran.is_empty() {
        return Ok(());
    }
    let input = PoseInput::cat(inputs);
    let n_points = input.points.dims()[1];
    let Some(canonical) =
        model.canonical(input.points, Tensor::cat(chosen, 0), input.objects.as_ref())
    else {
        return Ok(());
    };
    let values = canonical
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| ModelError::Shape(format!("reading the canonical coordinates: {e:?}")))?;
    let per = n_points * 3;
    if values.len() != per * ran.len() {
        return Err(ModelError::Shape(
            "the implicit decoder returned an unexpected shape".to_string(),
        ));
    }
    for (j, &i) in ran.iter().enumerate() {
        predictions[i].canonical = Some(
            values[per * j..per * (j + 1)]
                .chunks_exact(3)
                .map(|v| [v[0], v[1], v[2]])
                .collect(),
        );
    }
    Ok(())
}

/// The host copy of one batched pass's pose outputs, and its features on the device.
struct PassOutputs {
    quaternion: Vec<f64>,
    translation: Vec<f64>,
    size: Vec<f64>,
    /// f, `[B, D]`.
    feature: Tensor<2>,
}

impl PassOutputs {
    fn run(model: &DualPoseNet, input: PoseInput, batch: usize) -> Result<Self, ModelError> {
        let out = model.forward_explicit(input);
        let outputs = Self {
            quaternion: host(out.quaternion),
            translation: host(out.translation),
            size: host(out.size),
            feature: out.feature,
        };
        if outputs.quaternion.len() != 4 * batch
            || outputs.translation.len() != 3 * batch
            || outputs.size.len() != 3 * batch
        {
            return Err(ModelError::Shape(
                "the network returned unexpected output shapes".to_string(),
            ));
        }
        Ok(outputs)
    }

    /// Quaternion, translation and size of batch item `j`.
    fn pose(&self, j: usize) -> ([f64; 4], [f64; 3], [f64; 3]) {
        let q = &self.quaternion[4 * j..4 * j + 4];
        let t = &self.translation[3 * j..3 * j + 3];
        let s = &self.size[3 * j..3 * j + 3];
        (
            [q[0], q[1], q[2], q[3]],
            [t[0], t[1], t[2]],
            [s[0], s[1], s[2]],
        )
    }
}

/// The pose implied by the implicit decoder (the paper's "second way"): the Umeyama similarity
/// that maps the predicted canonical coordinates `canonical` onto the centred points `points`
/// (`p ~ sigma R q + t`), moved back by `centroid` and returned in the OpenCV frame. `None` when
/// the alignment is degenerate.
pub fn pose_from_implicit(
    canonical: &[[f32; 3]],
    points: &[[f32; 3]],
    centroid: [f64; 3],
) -> Option<Similarity> {
    let to_vec = |p: &[f32; 3]| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    let source: Vec<Vector3<f64>> = canonical.iter().map(to_vec).collect();
    let target: Vec<Vector3<f64>> = points.iter().map(to_vec).collect();
    let mut fit = dualpose_geometry::umeyama::umeyama(&source, &target).ok()?;
    fit.translation += Vector3::new(centroid[0], centroid[1], centroid[2]);
    Some(fit.flipped())
}

/// Indices of the points (flipped frame) whose canonical coordinates under a prediction
/// relative to `centroid`, `|quat2mat(q) (p - (t + c))| / |s|`, are closer to the origin than
/// `radius`: the official outlier filter between passes.
pub fn inliers(
    points: &[[f32; 3]],
    quaternion: [f64; 4],
    translation: [f64; 3],
    size: [f64; 3],
    centroid: [f64; 3],
    radius: f64,
) -> Vec<usize> {
    let camera_to_object: Matrix3<f64> = quat_wxyz_to_matrix(quaternion);
    let sigma = (size[0] * size[0] + size[1] * size[1] + size[2] * size[2])
        .sqrt()
        .max(1e-10);
    let origin = Vector3::new(
        translation[0] + centroid[0],
        translation[1] + centroid[1],
        translation[2] + centroid[2],
    );
    (0..points.len())
        .filter(|&i| {
            let p = Vector3::new(
                f64::from(points[i][0]),
                f64::from(points[i][1]),
                f64::from(points[i][2]),
            );
            (camera_to_object * (p - origin)).norm() / sigma < radius
        })
        .collect()
}

/// Refines a prediction's last pass and replaces its pose by the refined one, when every
/// configured pass ran (the official rule: a pass cut short for too few points leaves the
/// unrefined prediction of the last completed pass, and `refinement` stays `None`). `model` must
/// live on an autodiff device; the prepared input is moved there.
pub fn refine_prediction(
    model: &DualPoseNet,
    prediction: &mut InstancePrediction,
    settings: &RefineConfig,
    device: &Device,
) -> Result<(), ModelError> {
    let Some(prepared) = &prediction.prepared else {
        return Ok(());
    };
    if !prediction.complete {
        return Ok(());
    }
    let input = prepared.input.clone().to_device(device);
    let refined = refine_instance(model, &input, settings)?;
    let (pose, scales) = decode(
        refined.quaternion.map(f64::from),
        refined.translation.map(f64::from),
        refined.size.map(f64::from),
        prepared.centroid,
    );
    prediction.pose = pose;
    prediction.scales = scales;
    prediction.refinement = Some((refined.initial_loss, refined.best_loss, refined.steps));
    Ok(())
}
