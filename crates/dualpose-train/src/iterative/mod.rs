//! DualPoseNet (Iterative), the second stage: its checkpoints (`<run>/iterative/checkpoints/`,
//! each naming the first-stage checkpoint it was trained on), its training stage
//! ([`stage::IterativeStage`], trained by the one loop of [`crate::run`]) and the loaded stage
//! that prediction applies ([`SecondStage`]).
//!
//! The loss of one batch ([`stage_loss`]): the frozen first stage predicts each instance's pose
//! and feature; the observed points are mapped into the estimate's object frame; the refiner
//! predicts the residual; its ADD (ADD-S for symmetric objects) against the ground truth is the
//! loss of that iteration; the estimate is composed with the residual (no gradient through the
//! estimate, as DenseFusion) and the next iteration starts from it. The loss is the mean over
//! the iterations.

pub mod stage;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use dualpose_data::loader::SamplerState;
use dualpose_model::DualPoseNet;
use dualpose_model::iterative::{
    ResidualRefiner, ResidualRefinerConfig, compose, residual_loss, to_object_frame,
};
use dualpose_model::rotation::quaternion_to_matrix;
use serde::{Deserialize, Serialize};

use crate::batch::TrainingBatch;
use crate::checkpoint::{self, MODEL_FILE};
use crate::error::{Context, Result, TrainError, fail};

/// The second stage's folder inside a run folder.
pub(crate) const FOLDER: &str = "iterative";

/// The folder of the second stage inside a run folder.
pub fn stage_dir(run: &Path) -> PathBuf {
    run.join(FOLDER)
}

/// `state.json` of a second-stage checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterativeState {
    /// Steps completed, counted over both stages (the first is `first_stage.step`).
    pub step: usize,
    /// Data order after those steps.
    pub sampler: SamplerState,
    /// The refiner's configuration.
    pub refiner: ResidualRefinerConfig,
    /// Iterations it was trained with.
    pub iterations: usize,
    /// Points per instance it read in training (the first `iterative.loss_points` of each
    /// instance's points), which prediction gives it too; `None` in checkpoints written before
    /// it was recorded, for which prediction takes the configuration's `loss_points`
    /// ([`StageOverrides::points`]).
    #[serde(default)]
    pub input_points: Option<usize>,
    /// The first-stage checkpoint it refines: its step and the checksum of its `model.bpk`.
    pub first_stage: FirstStageRef,
    /// Checksums of `model.bpk` and `optim.bin`.
    #[serde(default)]
    pub checksums: BTreeMap<String, String>,
}

/// Which first-stage checkpoint a second stage belongs to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FirstStageRef {
    /// Its step.
    pub step: usize,
    /// XXH3-64 of its `model.bpk`.
    pub model_checksum: String,
}

impl FirstStageRef {
    /// The reference of the first-stage checkpoint `dir`.
    pub fn of(dir: &Path) -> Result<Self> {
        let state = checkpoint::read_state(dir)?;
        let path = dir.join(MODEL_FILE);
        let model_checksum = match state.checksums.get(MODEL_FILE) {
            Some(sum) => sum.clone(),
            None => dualpose_io::file_checksum(&path)
                .with_context(|| format!("reading {}", path.display()))?,
        };
        Ok(Self {
            step: state.step,
            model_checksum,
        })
    }
}

/// Reads the state of a second-stage checkpoint.
pub(crate) fn read_state(dir: &Path) -> Result<IterativeState> {
    checkpoint::read_state_as(dir)
}

/// Loads a second-stage checkpoint's refiner onto `device`, after verifying it.
pub fn load_refiner(dir: &Path, device: &Device) -> Result<(ResidualRefiner, IterativeState)> {
    let state = read_state(dir)?;
    checkpoint::verify_file(dir, &state.checksums, MODEL_FILE)?;
    let path = dir.join(MODEL_FILE);
    let refiner = state
        .refiner
        .init(device)
        .map_err(|e| TrainError::invalid(format!("{}: {e}", dir.display())))?
        .try_load_file(path.clone())
        .map_err(|e| TrainError::invalid(format!("loading {}: {e}", path.display())))?;
    Ok((refiner, state))
}

/// The newest second-stage checkpoint of the run folder `run`, if any.
pub(crate) fn newest(run: &Path) -> Result<Option<PathBuf>> {
    Ok(checkpoint::list(&stage_dir(run).join("checkpoints"))?
        .pop()
        .map(|(_, dir)| dir))
}

/// A trained second stage, ready to refine predictions.
pub struct SecondStage {
    /// The refiner, on the inference device.
    pub refiner: ResidualRefiner,
    /// Iterations to apply.
    pub iterations: usize,
    /// How many of the last pass's points it reads (the first ones, as in training; `None`:
    /// all).
    pub points: Option<usize>,
}

/// What a loaded second stage applies, when not what it was trained with.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StageOverrides {
    /// Iterations (`iterative.test_iterations`).
    pub iterations: Option<usize>,
    /// Points read per instance (`iterative.loss_points`, for checkpoints that do not record it).
    pub points: Option<usize>,
}

impl SecondStage {
    /// Loads the newest second stage of the run that the first-stage checkpoint `first` belongs
    /// to; it must have been trained on that checkpoint. `overrides` replace the trained
    /// iteration count, and the point count where the checkpoint records none.
    pub fn load(first: &Path, overrides: StageOverrides, device: &Device) -> Result<Self> {
        let run = checkpoint::run_folder(first);
        let Some(dir) = newest(&run)? else {
            fail!(
                "{} has no second stage ({} holds no checkpoint): train it with [iterative] enabled = true",
                run.display(),
                stage_dir(&run).join("checkpoints").display()
            );
        };
        let (refiner, state) = load_refiner(&dir, device)?;
        let wanted = FirstStageRef::of(first)?;
        if state.first_stage != wanted {
            fail!(
                "{} refines the first-stage checkpoint of step {} ({}), not {} (step {}, {})",
                dir.display(),
                state.first_stage.step,
                state.first_stage.model_checksum,
                first.display(),
                wanted.step,
                wanted.model_checksum
            );
        }
        Ok(Self {
            refiner,
            iterations: overrides.iterations.unwrap_or(state.iterations),
            points: state.input_points.or(overrides.points),
        })
    }
}

/// A plain tensor copied onto `device` (the autodiff device of the refiner).
fn onto<const D: usize>(tensor: Tensor<D>, device: &Device) -> Tensor<D> {
    Tensor::from_data(tensor.into_data(), device)
}

/// What the frozen first stage gives a batch, on its (plain) device.
pub(crate) struct FirstStageOutput {
    /// The points of the loss `[B, M, 3]` (centred, flipped frame).
    pub points: Tensor<3>,
    /// Their true object coordinates divided by the estimated diagonal `[B, M, 3]`.
    pub canonical: Tensor<3>,
    /// Estimated camera-to-object rotation `[B, 3, 3]`.
    pub rotation: Tensor<3>,
    /// Estimated translation `[B, 3]`.
    pub translation: Tensor<2>,
    /// Estimated box diagonal `[B, 1]`.
    pub diagonal: Tensor<2>,
    /// Pose feature `[B, D]`.
    pub feature: Tensor<2>,
}

/// Runs the first stage (a plain, non-autodiff network) on `batch`, keeping the first
/// `loss_points` points for the loss.
pub(crate) fn first_stage(
    first: &DualPoseNet,
    batch: &TrainingBatch,
    loss_points: usize,
) -> FirstStageOutput {
    let input = batch.input.clone();
    let [_, n, _] = input.points.dims();
    let points = input.points.clone().narrow(1, 0, loss_points.min(n));
    let out = first.forward_explicit(input);
    let diagonal = (out.size.powi_scalar(2).sum_dim(1) + 1e-12).sqrt();
    let truth = quaternion_to_matrix(batch.targets.quaternion.clone());
    let canonical = to_object_frame(
        points.clone(),
        truth,
        batch.targets.translation.clone(),
        diagonal.clone(),
    );
    FirstStageOutput {
        points,
        canonical,
        rotation: quaternion_to_matrix(out.quaternion),
        translation: out.translation,
        diagonal,
        feature: out.feature,
    }
}

/// The second stage's loss on one batch: the mean over `iterations` of [`residual_loss`], on
/// the refiner's (autodiff) device, and each iteration's value. `symmetric[i]` says whether
/// instance i is scored with ADD-S.
pub(crate) fn stage_loss(
    refiner: &ResidualRefiner,
    first: FirstStageOutput,
    symmetric: &[bool],
    iterations: usize,
    device: &Device,
) -> (Tensor<1>, Vec<f64>) {
    let weights: Vec<f32> = symmetric.iter().map(|&s| f32::from(u8::from(s))).collect();
    let symmetric = Tensor::<1>::from_data(TensorData::new(weights, [symmetric.len()]), device);
    let canonical = onto(first.canonical, device);
    let feature = onto(first.feature, device);
    let (mut rotation, mut translation) = (first.rotation, first.translation);
    let mut total: Option<Tensor<1>> = None;
    let mut values = Vec::with_capacity(iterations);
    for _ in 0..iterations.max(1) {
        let observed = to_object_frame(
            first.points.clone(),
            rotation.clone(),
            translation.clone(),
            first.diagonal.clone(),
        );
        let observed = onto(observed, device);
        let (dr, dt) = refiner.forward(observed.clone(), feature.clone());
        let loss = residual_loss(
            dr.clone(),
            dt.clone(),
            canonical.clone(),
            observed,
            symmetric.clone(),
        );
        values.push(f64::from(loss.clone().into_scalar::<f32>()));
        let plain = rotation.device();
        (rotation, translation) = compose(
            rotation,
            translation,
            first.diagonal.clone(),
            Tensor::from_data(dr.into_data(), &plain),
            Tensor::from_data(dt.into_data(), &plain),
        );
        total = Some(match total {
            Some(t) => t + loss,
            None => loss,
        });
    }
    let count = values.len() as f64;
    let total = total.map_or_else(|| Tensor::zeros([1], device), |t| t / count);
    (total, values)
}

/// Whether the instances of a batch are scored with ADD-S: the datasets' symmetric objects
/// (YCB-Video class indices, LineMOD object ids); NOCS sources have none (their symmetric
/// classes are canonicalised in the targets).
pub(crate) fn symmetric_of(classes: &[u8], dataset: DatasetFamily) -> Vec<bool> {
    classes
        .iter()
        .map(|&c| match dataset {
            DatasetFamily::Ycb => dualpose_data::ycb::is_symmetric(c),
            DatasetFamily::Linemod => dualpose_data::linemod::is_symmetric(u32::from(c)),
            DatasetFamily::Nocs => false,
        })
        .collect()
}

/// The dataset family of the training sources (the symmetric objects differ).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum DatasetFamily {
    /// NOCS-format.
    Nocs,
    /// YCB-Video.
    Ycb,
    /// LineMOD.
    Linemod,
}

/// The family of `config`'s training sources; mixing instance-level families is refused.
pub(crate) fn family_of(config: &crate::config::Config) -> Result<DatasetFamily> {
    use crate::config::SourceSection;
    let mut family = None;
    for source in &config.data.train {
        let f = match source {
            SourceSection::Nocs(_) => DatasetFamily::Nocs,
            SourceSection::Ycb(_) => DatasetFamily::Ycb,
            SourceSection::Linemod(_) => DatasetFamily::Linemod,
        };
        if family.is_some_and(|g| g != f) {
            fail!(
                "the second stage scores symmetric objects by dataset, and data.train mixes dataset kinds"
            );
        }
        family = Some(f);
    }
    Ok(family.unwrap_or(DatasetFamily::Nocs))
}

/// Refines a first-stage pose of one object with the loaded stage: `points` are the observed
/// points (OpenCV frame, metres) and `feature` the first stage's pose feature.
pub(crate) fn refine(
    stage: &SecondStage,
    pose: &dualpose_geometry::similarity::Similarity,
    points: &[dualpose_geometry::nalgebra::Vector3<f64>],
    feature: Tensor<2>,
    device: &Device,
) -> Result<dualpose_geometry::similarity::Similarity> {
    dualpose_model::iterative::refine_pose(
        &stage.refiner,
        pose,
        points,
        feature,
        stage.iterations,
        device,
    )
    .map_err(|e| TrainError::invalid(format!("second stage: {e}")))
}
