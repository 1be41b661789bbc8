//! DualPoseNet (Iterative), the second stage: its checkpoints (`<run>/iterative/checkpoints/`,
//! each naming the first-stage checkpoint it was trained on), its training stage
//! ([`stage::IterativeStage`], trained by the one loop of [`crate::run`]) and the loaded stage
//! that prediction applies ([`SecondStage`]).
//!
//! The loss of one batch ([`stage_loss`]): the frozen first stage predicts each instance's pose
//! and feature; the observed points are mapped into the estimate's object frame; the refiner
//! predicts the residual; its ADD (ADD-S for symmetric objects) against the ground truth, over
//! the object's model points (or the observed points, [`LossPoints`]), is the loss of that
//! iteration; the estimate is composed with the residual (no gradient through the
//! estimate, as DenseFusion) and the next iteration starts from it. The loss is the mean over
//! the iterations.

pub mod stage;

pub use crate::config::{LossPoints, StageCheckpoint, StageOverrides};
pub(crate) mod validate;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use dualpose_data::loader::SamplerState;
use dualpose_geometry::datasets::{Dataset, Level};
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
    let refiner = dualpose_model::init_for_loading(|| state.refiner.init(device))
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
    /// The step of its checkpoint.
    pub step: usize,
    /// Its checkpoint folder.
    pub dir: PathBuf,
}

impl SecondStage {
    /// Loads the second stage of the run that the first-stage checkpoint `first` belongs to
    /// (its best or newest checkpoint, as `overrides.checkpoint` says); it must have been
    /// trained on that checkpoint. `overrides` replace the trained iteration count, and the
    /// point count where the checkpoint records none.
    pub fn load(first: &Path, overrides: StageOverrides, device: &Device) -> Result<Self> {
        let run = checkpoint::run_folder(first);
        let best = checkpoint::best_dir(&stage_dir(&run).join("checkpoints"));
        let chosen = match overrides.checkpoint {
            StageCheckpoint::Best if best.join(checkpoint::STATE_FILE).is_file() => Some(best),
            _ => newest(&run)?,
        };
        let Some(dir) = chosen else {
            fail!(NotFound[stage_dir(&run).join("checkpoints")];
                "{} has no second stage ({} holds no checkpoint): train it with [iterative] enabled = true",
                run.display(),
                stage_dir(&run).join("checkpoints").display()
            );
        };
        let (refiner, state) = load_refiner(&dir, device)?;
        let wanted = FirstStageRef::of(first)?;
        if state.first_stage != wanted {
            fail!(Incompatible[&dir];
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
            step: state.step,
            dir,
        })
    }
}

/// The model points of the training caches' objects (`models.json`), by class id.
pub(crate) struct ModelPoints {
    points: BTreeMap<u8, Vec<f32>>,
    /// Every point of each model, to draw from anew (`iterative.model_points`).
    pools: BTreeMap<u8, Vec<[f32; 3]>>,
}

impl ModelPoints {
    /// The models of `config`'s training caches, then its validation cache
    /// ([`crate::prepare::cache_models`]).
    pub(crate) fn of_config(config: &crate::config::Config) -> Result<std::sync::Arc<Self>> {
        let mut points = BTreeMap::new();
        let mut pools = BTreeMap::new();
        for (class, model) in crate::prepare::cache_models(config)?.models {
            points.insert(class, model.points.into_iter().flatten().collect());
            pools.insert(class, model.pool);
        }
        Ok(std::sync::Arc::new(Self { points, pools }))
    }

    /// `count` points `[B, count, 3]` of each instance's model drawn anew from the whole model
    /// (without replacement where it has as many), with a generator seeded by `seed`: the
    /// points of `iterative.model_points`.
    pub(crate) fn drawn(
        &self,
        classes: &[u8],
        count: usize,
        seed: u64,
        device: &Device,
    ) -> Result<Tensor<3>> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut values = Vec::with_capacity(classes.len() * 3 * count);
        for class in classes {
            let pool = self.pools.get(class).map_or(&[][..], Vec::as_slice);
            if pool.is_empty() {
                fail!(Config["iterative.model_points"];
                    "iterative.model_points draws from every point of each model, and the cache's {} has none for class {class} (prepared before it kept them, or a NOCS source): delete the cache folder to prepare it anew, or leave iterative.model_points unset",
                    dualpose_data::models::MODELS_FILE
                );
            }
            if pool.len() >= count {
                for k in rand::seq::index::sample(&mut rng, pool.len(), count) {
                    values.extend_from_slice(&pool[k]);
                }
            } else {
                for _ in 0..count {
                    values.extend_from_slice(&pool[rng.random_range(0..pool.len())]);
                }
            }
        }
        Ok(Tensor::from_data(
            TensorData::new(values, [classes.len(), count, 3]),
            device,
        ))
    }

    /// Whether no cache held models.
    pub(crate) fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The model points `[B, M, 3]` (object frame, relative to the box centre, metres) of the
    /// instances of `classes`.
    pub(crate) fn of(&self, classes: &[u8], device: &Device) -> Result<Tensor<3>> {
        let mut values =
            Vec::with_capacity(classes.len() * 3 * dualpose_data::models::MODEL_POINTS);
        for class in classes {
            let Some(points) = self.points.get(class) else {
                fail!(Config["iterative.loss_on"];
                    "iterative.loss_on = \"model\" needs the model points of class {class}, and no training cache's {} holds them (NOCS sources have none: set iterative.loss_on = \"observed\")",
                    dualpose_data::models::MODELS_FILE
                );
            };
            values.extend_from_slice(points);
        }
        let m = dualpose_data::models::MODEL_POINTS;
        Ok(Tensor::from_data(
            TensorData::new(values, [classes.len(), m, 3]),
            device,
        ))
    }
}

/// A plain tensor copied onto `device` (the autodiff device of the refiner).
fn onto<const D: usize>(tensor: Tensor<D>, device: &Device) -> Tensor<D> {
    Tensor::from_data(tensor.into_data(), device)
}

/// What the frozen first stage gives a batch, on its (plain) device.
pub(crate) struct FirstStageOutput {
    /// The points the refiner reads `[B, N, 3]` (centred, flipped frame).
    pub points: Tensor<3>,
    /// The points of the loss `[B, M, 3]` (centred, flipped frame): the model points posed by
    /// the ground truth, or `None`: the refiner's points.
    pub loss_points: Option<Tensor<3>>,
    /// The true object coordinates of the loss points divided by the estimated diagonal
    /// `[B, M, 3]`.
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
/// `input_points` points for the refiner; `models` `[B, M, 3]` (object frame, metres) are the
/// points of the loss when given, else the refiner's points are.
pub(crate) fn first_stage(
    first: &DualPoseNet,
    batch: &TrainingBatch,
    input_points: usize,
    models: Option<Tensor<3>>,
) -> FirstStageOutput {
    let input = batch.input.clone();
    let [_, n, _] = input.points.dims();
    let points = input.points.clone().narrow(1, 0, input_points.min(n));
    let out = first.forward_explicit(input);
    let diagonal = (out.size.powi_scalar(2).sum_dim(1) + 1e-12).sqrt();
    let truth = quaternion_to_matrix(batch.targets.quaternion.clone());
    let translation = batch.targets.translation.clone();
    // Row form of the object-to-camera map: p = q R_c2o + t.
    let loss_points = models.map(|m| {
        let [b, _, _] = m.dims();
        m.matmul(truth.clone()) + translation.clone().reshape([b, 1, 3])
    });
    let canonical = to_object_frame(
        loss_points.clone().unwrap_or_else(|| points.clone()),
        truth,
        translation,
        diagonal.clone(),
    );
    FirstStageOutput {
        points,
        loss_points,
        canonical,
        rotation: quaternion_to_matrix(out.quaternion),
        translation: out.translation,
        diagonal,
        feature: out.feature,
    }
}

/// A random change of the first stage's estimates in training (`iterative.perturb_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Perturbation {
    /// Largest turn, radians.
    pub angle: f64,
    /// Largest shift along each axis, in units of the estimated diagonal.
    pub shift: f64,
    /// Seed of the batch's draws.
    pub seed: u64,
}

impl Perturbation {
    /// The perturbation of `[iterative]` for the batch of record `indices`, seeded by them and
    /// `seed` so that a resumed run draws the same; `None` when both sizes are 0.
    pub(crate) fn of(
        section: &crate::config::IterativeSection,
        seed: u64,
        indices: &[usize],
    ) -> Option<Self> {
        if section.perturb_degrees == 0.0 && section.perturb_translation == 0.0 {
            return None;
        }
        Some(Self {
            angle: section.perturb_degrees.to_radians(),
            shift: section.perturb_translation,
            seed: Self::seed_of(seed, indices),
        })
    }

    /// The seed of a batch's draws: `seed` mixed with its record `indices`, so that a resumed
    /// run draws the same.
    pub(crate) fn seed_of(seed: u64, indices: &[usize]) -> u64 {
        indices.iter().fold(seed ^ 0x9e37_79b9_7f4a_7c15, |h, &i| {
            (h ^ i as u64)
                .wrapping_mul(0x1000_0000_01b3)
                .rotate_left(17)
        })
    }

    /// The estimate `rotation` `[B, 3, 3]` (camera to object), `translation` `[B, 3]` turned
    /// and shifted: `R' = D R`, `t' = t + d u`, with D a turn about a uniform random axis by an
    /// angle uniform in `[0, angle]` and u uniform in `[-shift, shift]^3`.
    pub(crate) fn apply(
        &self,
        rotation: Tensor<3>,
        translation: Tensor<2>,
        diagonal: Tensor<2>,
    ) -> (Tensor<3>, Tensor<2>) {
        use dualpose_geometry::nalgebra::{Rotation3, Unit, Vector3};
        use rand::{Rng, SeedableRng};
        let [batch, _, _] = rotation.dims();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        let (mut turns, mut shifts) =
            (Vec::with_capacity(9 * batch), Vec::with_capacity(3 * batch));
        for _ in 0..batch {
            let axis = loop {
                let v = Vector3::from_fn(|_, _| rng.random_range(-1.0..=1.0));
                if (1e-3..=1.0).contains(&v.norm()) {
                    break Unit::new_normalize(v);
                }
            };
            let turn = Rotation3::from_axis_angle(&axis, rng.random_range(0.0..=self.angle));
            turns.extend((0..9).map(|k| turn[(k / 3, k % 3)] as f32));
            shifts.extend((0..3).map(|_| rng.random_range(-self.shift..=self.shift) as f32));
        }
        let device = rotation.device();
        let turns = Tensor::<3>::from_data(TensorData::new(turns, [batch, 3, 3]), &device);
        let shifts = Tensor::<2>::from_data(TensorData::new(shifts, [batch, 3]), &device);
        (turns.matmul(rotation), translation + shifts * diagonal)
    }
}

/// The second stage's loss on one batch: the mean over `iterations` of [`residual_loss`], on
/// the refiner's (autodiff) device, and each iteration's loss. `symmetric[i]` says whether
/// instance i is scored with ADD-S; `perturbation` changes the first stage's estimates first.
pub(crate) fn stage_loss(
    refiner: &ResidualRefiner,
    first: FirstStageOutput,
    symmetric: &[bool],
    iterations: usize,
    perturbation: Option<Perturbation>,
    device: &Device,
) -> (Tensor<1>, Vec<Tensor<1>>) {
    let canonical = onto(first.canonical, device);
    let feature = onto(first.feature, device);
    let (mut rotation, mut translation) = match perturbation {
        Some(p) => p.apply(first.rotation, first.translation, first.diagonal.clone()),
        None => (first.rotation, first.translation),
    };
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
        let target = match &first.loss_points {
            Some(points) => onto(
                to_object_frame(
                    points.clone(),
                    rotation.clone(),
                    translation.clone(),
                    first.diagonal.clone(),
                ),
                device,
            ),
            None => observed.clone(),
        };
        let (dr, dt) = refiner.forward(observed, feature.clone());
        let loss = residual_loss(dr.clone(), dt.clone(), canonical.clone(), target, symmetric);
        values.push(loss.clone());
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

/// Whether the instances of a batch are scored with ADD-S: the instance-level datasets'
/// symmetric objects ([`Dataset::is_symmetric`] of YCB-Video labels, LineMOD object ids);
/// category-level sources have none (their symmetric classes are canonicalised in the targets).
pub(crate) fn symmetric_of(classes: &[u8], dataset: Dataset) -> Vec<bool> {
    let instance_level = dataset.level() == Level::Instance;
    classes
        .iter()
        .map(|&c| instance_level && dataset.is_symmetric(u32::from(c)))
        .collect()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::IterativeSection;

    #[test]
    fn drawn_model_points_come_from_the_pool_and_repeat_for_one_seed() {
        let device = Device::flex();
        let pool: Vec<[f32; 3]> = (0..40).map(|k| [k as f32, 0.0, 1.0]).collect();
        let models = ModelPoints {
            points: BTreeMap::from([(3, vec![0.0; 1500])]),
            pools: BTreeMap::from([(3, pool), (4, Vec::new())]),
        };
        let host = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().expect("f32");
        let a = host(models.drawn(&[3, 3], 30, 7, &device).expect("drawn"));
        assert_eq!(a.len(), 2 * 30 * 3);
        let first: Vec<f32> = a[..90].iter().step_by(3).copied().collect();
        let mut distinct = first.clone();
        distinct.sort_by(f32::total_cmp);
        distinct.dedup();
        assert_eq!(distinct.len(), 30, "without replacement from 40");
        assert!(a.chunks(3).all(|p| p[2] == 1.0 && p[0] < 40.0));
        assert_ne!(&a[..90], &a[90..], "each item draws its own");
        assert_eq!(
            a,
            host(models.drawn(&[3, 3], 30, 7, &device).expect("drawn"))
        );
        assert_ne!(
            a,
            host(models.drawn(&[3, 3], 30, 8, &device).expect("drawn"))
        );
        // More than the pool: drawn with replacement. No pool: an error naming the key.
        assert_eq!(
            models.drawn(&[3], 100, 1, &device).expect("drawn").dims(),
            [1, 100, 3]
        );
        let err = models.drawn(&[4], 10, 1, &device).unwrap_err();
        assert!(
            matches!(err.root(), TrainError::Config { key, .. } if key == "iterative.model_points")
        );
    }

    #[test]
    fn a_perturbation_stays_within_its_sizes_and_repeats_for_the_same_batch() {
        let device = Device::flex();
        let section = IterativeSection {
            perturb_degrees: 15.0,
            perturb_translation: 0.05,
            ..IterativeSection::default()
        };
        assert!(Perturbation::of(&IterativeSection::default(), 0, &[1, 2]).is_none());
        let p = Perturbation::of(&section, 7, &[3, 9, 4]).expect("perturbation");
        let q = Perturbation::of(&section, 7, &[3, 9, 5]).expect("perturbation");
        assert_ne!(p.seed, q.seed, "another batch draws anew");
        let rotation = Tensor::<3>::from_data(
            TensorData::new(
                [[1f32, 0., 0.], [0., 0., -1.], [0., 1., 0.]]
                    .repeat(2)
                    .concat(),
                [2, 3, 3],
            ),
            &device,
        );
        let translation = Tensor::<2>::zeros([2, 3], &device);
        let diagonal = Tensor::<2>::from_floats([[0.2], [0.4]], &device);
        let run = |p: &Perturbation| {
            let (r, t) = p.apply(rotation.clone(), translation.clone(), diagonal.clone());
            let r = r.into_data().try_to_vec::<f32>().expect("r");
            let t = t.into_data().try_to_vec::<f32>().expect("t");
            (r, t)
        };
        let (r, t) = run(&p);
        assert_eq!(
            (r.clone(), t.clone()),
            run(&p),
            "the same draws for the same batch"
        );
        let base = [1f32, 0., 0., 0., 0., -1., 0., 1., 0.];
        for b in 0..2 {
            // The angle between the estimate and the perturbed one: trace(R'^T R) = 1 + 2 cos.
            let trace: f32 = (0..9).map(|k| r[9 * b + k] * base[k]).sum();
            let angle = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(angle <= 15.0 + 1e-3 && angle > 0.0, "{angle}");
            let most = 0.05 * [0.2, 0.4][b] + 1e-6;
            assert!(t[3 * b..3 * b + 3].iter().all(|v| v.abs() <= most), "{t:?}");
        }
    }
}
