//! Training the second stage: steps `iterative.start..optim.max_steps` on the training caches,
//! the first stage frozen at its checkpoint of step `start`, with checkpoints, exact resume and
//! a log in `<run>/iterative/`, through the one loop of [`crate::run`].

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::Device;
use dualpose_model::DualPoseNet;
use dualpose_model::iterative::{ResidualRefiner, ResidualRefinerConfig};

use super::validate::ValidationSet;
use super::{
    FOLDER, FirstStageRef, IterativeState, LossPoints, ModelPoints, Perturbation, first_stage,
    stage_loss, symmetric_of,
};
use crate::batch::{CacheDataset, PoseBatcher, TrainingBatch};
use crate::checkpoint;
use crate::config::Config;
use crate::error::{Result, TrainError, fail};
use crate::schedule::Schedule;
use crate::stage::{CheckpointHeader, Fresh, Logged, MakeBatch, Stage, StageFacts, StepLoss};

/// The second stage: the residual refiner of `[iterative]` on the frozen first stage.
pub struct IterativeStage<'a> {
    config: &'a Config,
    device: Device,
    autodiff: Device,
    first: DualPoseNet,
    first_dir: PathBuf,
    first_ref: FirstStageRef,
    refiner_config: ResidualRefinerConfig,
    family: dualpose_geometry::datasets::Dataset,
    /// The training caches' model points, for `loss_on = "model"`.
    models: Option<std::sync::Arc<ModelPoints>>,
    /// The validation records and models, for the best checkpoint.
    validation: Option<ValidationSet>,
}

impl<'a> IterativeStage<'a> {
    /// The second stage of the run folder `run_dir` on `device`: loads the first stage's
    /// checkpoint of step `iterative.start` (which must exist). With the validation records
    /// `val_set` (and instance-level models), each validation measures the ADD(-S) after the
    /// last iteration, which picks the best checkpoint.
    pub fn new(
        config: &'a Config,
        run_dir: &Path,
        device: &Device,
        val_set: Option<CacheDataset>,
    ) -> Result<Self> {
        let start = config.iterative.start;
        let first_dir = checkpoint::step_dir(&run_dir.join("checkpoints"), start);
        if !first_dir.join(checkpoint::STATE_FILE).is_file() {
            fail!(NotFound[&first_dir];
                "the second stage starts from the first stage's checkpoint of step {start}, and {} is missing",
                first_dir.display()
            );
        }
        let first_ref = FirstStageRef::of(&first_dir)?;
        // Read once, for the loss and the validation.
        let models = ModelPoints::of_config(config)?;
        let (first, state) = checkpoint::load_model(&first_dir, device)?;
        if state.model != config.model_config()? {
            fail!(Incompatible[&first_dir];
                "the [model] section differs from the first-stage checkpoint {} that the second stage refines",
                first_dir.display()
            );
        }
        Ok(Self {
            config,
            device: device.clone(),
            autodiff: device.clone().autodiff(),
            first,
            first_dir,
            first_ref,
            refiner_config: config.iterative_config()?,
            family: config.training_dataset()?,
            models: (config.iterative.loss_on == LossPoints::Model).then(|| models.clone()),
            validation: match val_set {
                Some(records) => ValidationSet::of(config, records, models)?,
                None => None,
            },
        })
    }
}

impl Stage for IterativeStage<'_> {
    type Module = ResidualRefiner;
    type Batch = TrainingBatch;

    /// Its terms are `add_1` … `add_K`: the ADD (ADD-S for symmetric objects) of each
    /// iteration, in units of the box diagonal; the logged loss is their mean.
    fn facts(&self) -> StageFacts {
        let (adam, placement) = self.config.optim.adam();
        StageFacts {
            label: "second stage".into(),
            folder: FOLDER.into(),
            lr_key: "iterative.lr".into(),
            terms: term_names(self.config.iterative.iterations),
            logged: Logged::MeanOfTerms,
            first_step: self.first_ref.step,
            last_step: self.config.optim.max_steps,
            schedule: Schedule::of_iterative(&self.config.iterative),
            adam,
            placement,
            data_parallel: false,
        }
    }

    fn device(&self) -> &Device {
        &self.device
    }

    /// Batches on the plain device: the first stage runs on it without gradients.
    fn batcher(&self) -> MakeBatch<TrainingBatch> {
        let device = self.device.clone();
        Box::new(move |records, indices, _| PoseBatcher.stack(records, indices, &device))
    }

    /// A new refiner (zero output layers: the identity) at step `iterative.start`, the data
    /// order continuing the first stage's.
    fn fresh(&self) -> Result<Fresh<ResidualRefiner>> {
        let module = self
            .refiner_config
            .init_seeded(self.config.optim.seed.wrapping_add(1), &self.autodiff)
            .map_err(|e| TrainError::invalid(format!("[iterative]: {e}")))?;
        Ok(Fresh {
            module,
            step: self.first_ref.step,
            sampler: checkpoint::read_state(&self.first_dir)?.sampler,
        })
    }

    fn module_for(&self, dir: &Path, state: serde_json::Value) -> Result<ResidualRefiner> {
        let state: IterativeState = checkpoint::state_from(dir, state)?;
        if state.refiner != self.refiner_config || state.first_stage != self.first_ref {
            fail!(Incompatible[dir];
                "{} was trained with another [iterative] network or first stage (a resumed run keeps both)",
                dir.display()
            );
        }
        dualpose_model::init_for_loading(|| self.refiner_config.init(&self.autodiff))
            .map_err(|e| TrainError::invalid(format!("{}: {e}", dir.display())))
    }

    fn loss(&self, refiner: &ResidualRefiner, batch: &TrainingBatch) -> Result<StepLoss> {
        let it = &self.config.iterative;
        let models = match (&self.models, it.model_points) {
            (Some(m), None) => Some(m.of(&batch.classes, &self.device)?),
            (Some(m), Some(count)) => {
                let seed =
                    Perturbation::seed_of(self.config.optim.seed ^ 0x6d6f_6465, &batch.indices);
                Some(m.drawn(&batch.classes, count, seed, &self.device)?)
            }
            (None, _) => None,
        };
        let first = first_stage(&self.first, batch, it.loss_points, models);
        let symmetric = symmetric_of(&batch.classes, self.family);
        let perturbation = Perturbation::of(it, self.config.optim.seed, &batch.indices);
        let (total, terms) = stage_loss(
            refiner,
            first,
            &symmetric,
            it.iterations,
            perturbation,
            &self.autodiff,
        );
        Ok(StepLoss {
            total,
            terms: term_names(it.iterations).into_iter().zip(terms).collect(),
        })
    }

    /// The mean ADD(-S) over model points after the last iteration, in units of the estimated
    /// diagonal, over `[data.val]`.
    fn validate(&self, refiner: &ResidualRefiner) -> Result<Option<f64>> {
        let Some(validation) = &self.validation else {
            return Ok(None);
        };
        let it = &self.config.iterative;
        validation
            .second_stage_add(
                &self.first,
                &refiner.valid(),
                it.loss_points,
                it.iterations,
                &self.device,
            )
            .map(Some)
    }

    fn state_json(&self, header: CheckpointHeader) -> Result<String> {
        let state = IterativeState {
            step: header.step,
            sampler: header.sampler,
            refiner: self.refiner_config.clone(),
            iterations: self.config.iterative.iterations,
            // The first stage's batches hold the network's points; the refiner reads the first
            // `loss_points` of them.
            input_points: Some(
                self.config
                    .iterative
                    .loss_points
                    .min(self.config.model_config()?.n_points),
            ),
            first_stage: self.first_ref.clone(),
            checksums: header.checksums,
        };
        Ok(serde_json::to_string_pretty(&state)?)
    }

    fn describe(&self) -> String {
        format!(
            "{} iterations, ADD over the {} points, first stage frozen at step {}",
            self.config.iterative.iterations,
            match self.config.iterative.loss_on {
                LossPoints::Model => "model",
                LossPoints::Observed => "observed",
            },
            self.first_ref.step
        )
    }
}

/// The second stage's term names, `add_1` … `add_K`.
fn term_names(iterations: usize) -> Vec<String> {
    (1..=iterations.max(1))
        .map(|k| format!("add_{k}"))
        .collect()
}
