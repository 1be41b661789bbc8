//! The one prediction seam of evaluation, inference and Python: [`PoseEstimator`], which each
//! model's predictor implements, and [`LoadedModel`], which loads the predictor of whatever
//! model a checkpoint's `state.json` records.
//!
//! DualPoseNet's [`Predictor`]: an object's masked pixels → the network's points → the 3-pass
//! outlier-filtered inference → the explicit pose, and on request the implicit decoder's pose
//! (Umeyama), the refined pose (pose consistency), the second stage's, and VI-Net's rotation on
//! its translation and size. VI-Net's: `VINetEstimator`, behind [`VINetPredictor`].

use std::path::Path;
use std::time::Instant;

use burn::tensor::Device;
use dualpose_data::instance::InstancePixels;
use dualpose_geometry::camera::flip;
use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::similarity::Similarity;
use dualpose_model::infer::{
    InferConfig, InstancePrediction, Observation, pose_from_implicit, predict_instances,
    refine_prediction,
};
use dualpose_model::refine::RefineConfig;
use dualpose_model::{DualPoseNet, DualPoseNetConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::{self, TrainerState};
use crate::error::{Result, TrainError, fail};
use crate::iterative::{SecondStage, StageOverrides};
use crate::vinet::estimate::VINetEstimator;
use crate::vinet::predict::VINetRotation;

pub use crate::pose::PoseEstimate;

/// What every model's predictor does: the poses of masked objects.
pub trait PoseEstimator {
    /// The model's kind, as `state.json` records it (`dualposenet`, `vinet`).
    fn kind(&self) -> &'static str;
    /// The fewest pixels an object needs to be estimated.
    fn min_points(&self) -> usize;
    /// Estimates the objects `pixels` (OpenCV frame, metres) of class `classes[i]` (the label
    /// value: NOCS class id 1..6, YCB-Video class index, LineMOD object id; where known, and a
    /// model that needs it says so), object `i` sampled with `rngs[i]`.
    fn predict_objects(
        &self,
        pixels: &[InstancePixels],
        classes: &[Option<u8>],
        rngs: &mut [ChaCha8Rng],
    ) -> Result<Vec<Prediction>>;

    /// Estimates one object, sampled with `rng`.
    fn predict_one(
        &self,
        pixels: &InstancePixels,
        class: Option<u8>,
        mut rng: ChaCha8Rng,
    ) -> Result<Prediction> {
        let predictions = self.predict_objects(
            std::slice::from_ref(pixels),
            &[class],
            std::slice::from_mut(&mut rng),
        )?;
        predictions
            .into_iter()
            .next()
            .ok_or_else(|| TrainError::invalid("the predictor returned no prediction"))
    }
}

impl PoseEstimator for Predictor {
    fn kind(&self) -> &'static str {
        "dualposenet"
    }

    fn min_points(&self) -> usize {
        self.infer.min_points
    }

    /// [`Predictor::predict_many`]; a network without an object input does not read the
    /// classes.
    fn predict_objects(
        &self,
        pixels: &[InstancePixels],
        classes: &[Option<u8>],
        rngs: &mut [ChaCha8Rng],
    ) -> Result<Vec<Prediction>> {
        self.predict_many(pixels, classes, rngs)
    }
}

/// VI-Net with its own translation and size: its pose is [`Prediction::vinet`].
pub struct VINetPredictor {
    /// Both networks.
    pub estimator: VINetEstimator,
    /// The fewest pixels an object needs (`[infer] min_points`).
    pub min_points: usize,
}

impl PoseEstimator for VINetPredictor {
    fn kind(&self) -> &'static str {
        crate::vinet::KIND
    }

    fn min_points(&self) -> usize {
        self.min_points
    }

    fn predict_objects(
        &self,
        pixels: &[InstancePixels],
        classes: &[Option<u8>],
        rngs: &mut [ChaCha8Rng],
    ) -> Result<Vec<Prediction>> {
        let poses = self
            .estimator
            .estimate(pixels, classes, rngs, self.min_points)?;
        Ok(poses
            .into_iter()
            .zip(pixels)
            .map(|(pose, p)| Prediction {
                vinet: pose,
                passes: usize::from(pose.is_some()),
                points_used: if pose.is_some() { p.len() } else { 0 },
                ..Prediction::empty()
            })
            .collect())
    }
}

/// The predictor of a checkpoint, by the model kind its `state.json` records.
pub enum LoadedModel {
    /// DualPoseNet, with its checkpoint's state.
    DualPoseNet(Box<Predictor>, Box<TrainerState>),
    /// VI-Net (its rotation checkpoint and its run folder's translation-and-size stage).
    VINet(Box<VINetPredictor>),
}

impl LoadedModel {
    /// Loads the checkpoint `dir` onto `device`: DualPoseNet with `infer` and, when given, the
    /// refinement settings; VI-Net with `infer`'s `min_points` (refinement is DualPoseNet's, so
    /// asking for it there is an error).
    pub fn load(
        dir: &Path,
        device: &Device,
        infer: InferConfig,
        refine: Option<RefineConfig>,
    ) -> Result<Self> {
        match checkpoint::model_kind(dir)?.as_str() {
            crate::vinet::KIND => {
                if refine.is_some() {
                    fail!(Incompatible[dir];
                        "refinement (the refined learning of pose consistency) is DualPoseNet's; {} holds a VI-Net checkpoint",
                        dir.display()
                    );
                }
                Ok(Self::VINet(Box::new(VINetPredictor {
                    estimator: VINetEstimator::load(dir, device)?,
                    min_points: infer.min_points,
                })))
            }
            _ => {
                let (predictor, state) = Predictor::load(dir, device, infer, refine)?;
                Ok(Self::DualPoseNet(Box::new(predictor), Box::new(state)))
            }
        }
    }

    /// The predictor behind the seam.
    pub fn estimator(&self) -> &dyn PoseEstimator {
        match self {
            Self::DualPoseNet(p, _) => p.as_ref(),
            Self::VINet(p) => p.as_ref(),
        }
    }

    /// The checkpoint's step.
    pub fn step(&self) -> usize {
        match self {
            Self::DualPoseNet(_, state) => state.step,
            Self::VINet(p) => p.estimator.state.header.step,
        }
    }

    /// DualPoseNet's predictor, for what only it has (`what` names it in the error otherwise).
    pub fn dualposenet(&mut self, what: &str) -> Result<&mut Predictor> {
        match self {
            Self::DualPoseNet(p, _) => Ok(p.as_mut()),
            Self::VINet(_) => fail!(
                "{what} is DualPoseNet's; this checkpoint is VI-Net's (its pose is the vinet variant)"
            ),
        }
    }
}

/// Everything predicted for one object.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// The explicit decoder's pose; `None` when the object had too few points for a pass.
    pub explicit: Option<PoseEstimate>,
    /// The implicit decoder's pose, when asked for and the network has the decoder.
    pub implicit: Option<PoseEstimate>,
    /// The refined pose, when the predictor refines.
    pub refined: Option<PoseEstimate>,
    /// The explicit pose after the second stage, when the predictor has one.
    pub iterative: Option<PoseEstimate>,
    /// The refined pose after the second stage, when the predictor has both.
    pub refined_iterative: Option<PoseEstimate>,
    /// VI-Net's pose: with its own translation and size from a VI-Net checkpoint
    /// ([`VINetPredictor`]), or its rotation with DualPoseNet's explicit translation and size
    /// when DualPoseNet's predictor has a VI-Net ([`Predictor::load_vinet`]).
    pub vinet: Option<PoseEstimate>,
    /// Passes of the outlier-filtered inference that ran.
    pub passes: usize,
    /// Points of the last pass.
    pub points_used: usize,
    /// The consistency loss before and after refinement and the steps taken.
    pub refinement: Option<(f32, f32, usize)>,
    /// Seconds spent refining.
    pub refine_seconds: f64,
}

impl Prediction {
    /// No estimate.
    pub fn empty() -> Self {
        Self {
            explicit: None,
            implicit: None,
            refined: None,
            iterative: None,
            refined_iterative: None,
            vinet: None,
            passes: 0,
            points_used: 0,
            refinement: None,
            refine_seconds: 0.0,
        }
    }
}

/// Test-time refinement: the network on an autodiff device and the settings.
pub struct Refiner {
    /// The network on `device` (weights identical to the inference network's).
    pub model: DualPoseNet,
    /// An autodiff device.
    pub device: Device,
    /// Learning rate, stop rule and loss.
    pub settings: RefineConfig,
}

/// A trained network ready to predict objects.
pub struct Predictor {
    /// The inference network.
    pub model: DualPoseNet,
    /// Its configuration.
    pub config: DualPoseNetConfig,
    /// The inference device.
    pub device: Device,
    /// The outlier-filtered inference settings.
    pub infer: InferConfig,
    /// Refinement, when enabled.
    pub refiner: Option<Refiner>,
    /// Whether to compute the implicit decoder's pose too.
    pub implicit: bool,
    /// The most objects [`Predictor::predict_many`] puts in one forward.
    pub max_batch: usize,
    /// DualPoseNet (Iterative)'s second stage, when loaded ([`Predictor::with_second_stage`]).
    pub second: Option<SecondStage>,
    /// A VI-Net whose rotation replaces the explicit one, when loaded
    /// ([`Predictor::load_vinet`]).
    pub vinet: Option<VINetRotation>,
}

/// The default of [`Predictor::max_batch`]: more objects than a NOCS image usually holds, few
/// enough that the paper network's batched forward stays small (about 5 MB per object).
pub const DEFAULT_MAX_BATCH: usize = 32;

/// The sampling generator of object `object` of image `image`: one independent stream per
/// object, so that predicting the objects of an image together or one by one draws the same
/// points.
pub fn object_rng(seed: u64, image: usize, object: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ image as u64);
    rng.set_stream(object as u64);
    rng
}

impl Predictor {
    /// Loads the checkpoint `dir` onto `device` (and, when `refine` is given, a second copy on
    /// its autodiff device for refinement).
    pub fn load(
        dir: &Path,
        device: &Device,
        infer: InferConfig,
        refine: Option<RefineConfig>,
    ) -> Result<(Self, TrainerState)> {
        let (model, state) = checkpoint::load_model(dir, device)?;
        let mut predictor = Self {
            model,
            config: state.model.clone(),
            device: device.clone(),
            infer,
            refiner: None,
            implicit: false,
            max_batch: DEFAULT_MAX_BATCH,
            second: None,
            vinet: None,
        };
        if let Some(settings) = refine {
            predictor.load_refiner(dir, settings)?;
        }
        Ok((predictor, state))
    }

    /// Enables refinement with `settings`: loads a second copy of the checkpoint `dir` (the one
    /// this predictor was loaded from) on the autodiff device.
    pub fn load_refiner(&mut self, dir: &Path, settings: RefineConfig) -> Result<()> {
        let autodiff = self.device.clone().autodiff();
        let (model, _) = checkpoint::load_model(dir, &autodiff)?;
        self.refiner = Some(Refiner {
            model,
            device: autodiff,
            settings,
        });
        Ok(())
    }

    /// Adds the second stage trained on the checkpoint `dir` (see [`SecondStage::load`]).
    pub fn with_second_stage(mut self, dir: &Path, overrides: StageOverrides) -> Result<Self> {
        self.load_second_stage(dir, overrides)?;
        Ok(self)
    }

    /// Loads the second stage trained on the checkpoint `dir` into this predictor.
    pub fn load_second_stage(&mut self, dir: &Path, overrides: StageOverrides) -> Result<()> {
        self.second = Some(SecondStage::load(dir, overrides, &self.device)?);
        Ok(())
    }

    /// Loads the VI-Net checkpoint `path` (see `VINetRotation::load`): each prediction then
    /// also has [`Prediction::vinet`], VI-Net's rotation on the explicit translation and size.
    pub fn load_vinet(&mut self, path: &Path) -> Result<()> {
        self.vinet = Some(VINetRotation::load(path, &self.device)?);
        Ok(())
    }

    /// Predicts one object of label `class` (where known) from its masked pixels (OpenCV frame,
    /// metres).
    pub fn predict<R: Rng>(
        &self,
        pixels: &InstancePixels,
        class: Option<u8>,
        rng: &mut R,
    ) -> Result<Prediction> {
        let mut predictions = self.predict_many(
            std::slice::from_ref(pixels),
            &[class],
            std::slice::from_mut(rng),
        )?;
        Ok(predictions.remove(0))
    }

    /// Predicts several objects (of one image, or of several) of the labels `classes` (where
    /// known; a network with an object input needs them), object `i` sampled with `rngs[i]`:
    /// each pass of the outlier-filtered inference runs as one batched forward over
    /// the objects still running, which equals predicting them one by one with the same
    /// generators up to float rounding. Refinement stays per object.
    pub fn predict_many<R: Rng>(
        &self,
        pixels: &[InstancePixels],
        classes: &[Option<u8>],
        rngs: &mut [R],
    ) -> Result<Vec<Prediction>> {
        if classes.len() != pixels.len() {
            return Err(TrainError::invalid(format!(
                "{} objects but {} classes",
                pixels.len(),
                classes.len()
            )));
        }
        let network_points: Vec<_> = pixels.iter().map(|p| p.network_points()).collect();
        let observations: Vec<Observation<'_>> = network_points
            .iter()
            .zip(classes)
            .map(|((points, colours), &object)| Observation {
                points,
                colours,
                object,
            })
            .collect();
        if rngs.len() != observations.len() {
            return Err(TrainError::invalid(format!(
                "{} objects but {} random generators",
                observations.len(),
                rngs.len()
            )));
        }
        let chunk = self.max_batch.max(1);
        let mut predictions = Vec::with_capacity(observations.len());
        let chunks = observations
            .chunks(chunk)
            .zip(rngs.chunks_mut(chunk))
            .zip(pixels.chunks(chunk));
        for ((objects, generators), chunk_pixels) in chunks {
            let firsts = predict_instances(
                &self.model,
                &self.config,
                objects,
                &self.infer,
                generators,
                self.implicit,
                &self.device,
            )?;
            let at = predictions.len();
            for first in firsts {
                predictions.push(self.finish(first)?);
            }
            self.add_vinet(chunk_pixels, &mut predictions[at..], generators)?;
        }
        Ok(predictions)
    }

    /// VI-Net's rotations of objects with an explicit pose, on its translation and size
    /// (object `i` sampled with `rngs[i]`, after the passes' draws), when the predictor has a
    /// VI-Net.
    fn add_vinet<R: Rng>(
        &self,
        pixels: &[InstancePixels],
        predictions: &mut [Prediction],
        rngs: &mut [R],
    ) -> Result<()> {
        let Some(vinet) = &self.vinet else {
            return Ok(());
        };
        let (mut indices, mut objects, mut generators) = (Vec::new(), Vec::new(), Vec::new());
        for (i, ((p, prediction), rng)) in pixels
            .iter()
            .zip(predictions.iter())
            .zip(rngs.iter_mut())
            .enumerate()
        {
            if let Some(explicit) = prediction.explicit {
                indices.push(i);
                objects.push((p, explicit.pose));
                generators.push(rng);
            }
        }
        let rotations = vinet.rotations(&objects, &mut generators)?;
        for (i, rotation) in indices.into_iter().zip(rotations) {
            let prediction = &mut predictions[i];
            if let (Some(explicit), Some(rotation)) = (prediction.explicit, rotation) {
                prediction.vinet = Some(PoseEstimate {
                    pose: Similarity {
                        rotation,
                        ..explicit.pose
                    },
                    scales: explicit.scales,
                });
            }
        }
        Ok(())
    }

    /// The estimates of one object from its passes: the explicit pose, and on request the
    /// implicit decoder's and the refined one.
    fn finish(&self, first: InstancePrediction) -> Result<Prediction> {
        let mut prediction = Prediction {
            passes: first.passes,
            points_used: first.points_used,
            ..Prediction::empty()
        };
        if first.passes == 0 {
            return Ok(prediction);
        }
        prediction.explicit = Some(PoseEstimate {
            pose: first.pose,
            scales: first.scales,
        });
        if self.implicit {
            prediction.implicit = implicit_pose(&first);
        }
        // The second stage reads the last pass's points (the first as many as it read in
        // training) and feature, once for each pose.
        let second = self.second.as_ref().and_then(|stage| {
            let mut points = last_pass_points(&first)?;
            if let Some(n) = stage.points {
                points.truncate(n);
            }
            Some((stage, points, first.feature.clone()?))
        });
        let scales = first.scales;
        let iterate = |pose: &Similarity| -> Result<Option<PoseEstimate>> {
            let Some((stage, points, feature)) = &second else {
                return Ok(None);
            };
            let pose =
                crate::iterative::refine(stage, pose, points, feature.clone(), &self.device)?;
            Ok(Some(PoseEstimate { pose, scales }))
        };
        prediction.iterative = iterate(&first.pose)?;
        if let Some(refiner) = &self.refiner {
            let mut refined = first;
            let start = Instant::now();
            refine_prediction(
                &refiner.model,
                &mut refined,
                &refiner.settings,
                &refiner.device,
            )?;
            prediction.refine_seconds = start.elapsed().as_secs_f64();
            prediction.refinement = refined.refinement;
            prediction.refined = Some(PoseEstimate {
                pose: refined.pose,
                scales: refined.scales,
            });
            prediction.refined_iterative = iterate(&refined.pose)?;
        }
        Ok(prediction)
    }
}

/// The sampled points of the last pass as the network saw them (centred, flipped frame) and
/// their centroid.
fn pass_points(first: &InstancePrediction) -> Option<(Vec<[f32; 3]>, [f64; 3])> {
    let prepared = first.prepared.as_ref()?;
    let p = prepared
        .input
        .points
        .clone()
        .into_data()
        .try_to_vec::<f32>()
        .ok()?;
    let points = p.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    Some((points, prepared.centroid))
}

/// The sampled points of the last pass in the OpenCV camera frame (metres): the network's
/// centred, flipped points moved back by the centroid and flipped again.
fn last_pass_points(first: &InstancePrediction) -> Option<Vec<Vector3<f64>>> {
    let (points, c) = pass_points(first)?;
    Some(
        points
            .iter()
            .map(|q| flip(&(Vector3::from(q.map(f64::from)) + Vector3::from(c))))
            .collect(),
    )
}

/// The implicit decoder's pose of the last pass: Umeyama of its canonical coordinates (computed
/// in that pass) onto the pass's points; `None` without the decoder or for a degenerate
/// alignment.
fn implicit_pose(first: &InstancePrediction) -> Option<PoseEstimate> {
    let canonical = first.canonical.as_ref()?;
    let (points, centroid) = pass_points(first)?;
    pose_from_implicit(canonical, &points, centroid).map(|pose| PoseEstimate {
        pose,
        scales: first.scales,
    })
}
