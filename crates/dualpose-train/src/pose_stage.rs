//! DualPoseNet's own training, the first stage of a run: the network, the two-term loss
//! (explicit + λ·implicit), validation on `[data.val]`, and `state.json` with the network's
//! configuration.

use std::path::Path;
use std::sync::Arc;

use burn::module::Module;
use burn::tensor::Device;
use dualpose_model::loss::{LossTerms, training_loss};
use dualpose_model::symmetric_loss::invariant_training_loss;
use dualpose_model::{DualPoseNet, DualPoseNetConfig};

use crate::batch::{CacheDataset, PoseBatcher, TrainingBatch};
use crate::checkpoint::{self, TrainerState};
use crate::config::Config;
use crate::error::{Context, Result, fail};
use crate::iterative::validate::ValidationSet;
use crate::stage::{CheckpointHeader, Fresh, MakeBatch, Stage, StageFacts, StepLoss, scalar};
use crate::symmetries::SymmetryTable;

/// The first stage's folder inside the run folder: the run folder itself.
pub const FOLDER: &str = "";

/// The first stage: DualPoseNet trained from `[model]` and `[optim]`.
pub struct PoseStage<'a> {
    config: &'a Config,
    model_config: DualPoseNetConfig,
    device: Device,
    val_set: Option<CacheDataset>,
    /// `iterative.start_margin` and what it is measured on.
    margin: Option<(f64, ValidationSet)>,
    /// The classes' symmetries, for the invariant loss (`optim.symmetry`).
    symmetries: Option<Arc<SymmetryTable>>,
}

impl<'a> PoseStage<'a> {
    /// The stage of `config` on `device` (plain; its autodiff version holds the network), with
    /// the validation records `val_set`.
    pub fn new(config: &'a Config, device: &Device, val_set: Option<CacheDataset>) -> Result<Self> {
        let it = &config.iterative;
        let margin = match &val_set {
            Some(records) if it.enabled && it.start_margin > 0.0 => {
                let models = crate::iterative::ModelPoints::of_config(config)?;
                let Some(set) = ValidationSet::of(config, records.clone(), models)? else {
                    fail!(Config["iterative.start_margin"];
                        "iterative.start_margin measures the ADD over model points, and the caches hold none (NOCS sources): set it to 0"
                    );
                };
                Some((it.start_margin, set))
            }
            _ => None,
        };
        Ok(Self {
            config,
            model_config: config.model_config()?,
            device: device.clone(),
            val_set,
            margin,
            symmetries: SymmetryTable::of_config(config)?,
        })
    }
}

impl Stage for PoseStage<'_> {
    type Module = DualPoseNet;
    type Batch = TrainingBatch;

    fn facts(&self) -> StageFacts {
        let terms = ["loss_exp", "loss_im"];
        let last = self.config.first_stage_steps();
        StageFacts::first_stage("first stage", &terms, last, &self.config.optim)
    }

    fn device(&self) -> &Device {
        &self.device
    }

    /// Batches are made on the autodiff device, with their symmetry targets under the invariant
    /// loss.
    fn batcher(&self) -> MakeBatch<TrainingBatch> {
        let device = self.device.clone().autodiff();
        let symmetries = self.symmetries.clone();
        Box::new(move |records, indices, _| {
            stack_with_symmetry(records, indices, symmetries.as_deref(), &device)
        })
    }

    /// A network drawn on the host from `optim.seed`, so every backend starts from the same one.
    fn fresh(&self) -> Result<Fresh<DualPoseNet>> {
        let seed = self.config.optim.seed;
        let module = self
            .model_config
            .init_seeded(seed, &self.device.clone().autodiff())
            .context("building the network")?;
        Ok(Fresh::at_start(module, seed))
    }

    fn module_for(&self, dir: &Path, state: serde_json::Value) -> Result<DualPoseNet> {
        let state = checkpoint::dualposenet_state(dir, state)?;
        if state.model != self.model_config {
            fail!(
                "the [model] section differs from the checkpoint {} (a resumed run keeps its network)",
                dir.display()
            );
        }
        let device = self.device.clone().autodiff();
        dualpose_model::init_for_loading(|| self.model_config.init(&device))
            .context("building the network of the checkpoint")
    }

    fn loss(&self, model: &DualPoseNet, batch: &TrainingBatch) -> Result<StepLoss> {
        let terms = batch_loss(model, batch, self.config);
        Ok(StepLoss {
            total: terms.total,
            terms: vec![
                ("loss_exp".into(), terms.explicit),
                ("loss_im".into(), terms.implicit),
            ],
        })
    }

    fn validate(&self, model: &DualPoseNet) -> Result<Option<f64>> {
        self.val_set
            .as_ref()
            .map(|val| {
                let symmetries = self.symmetries.as_deref();
                validation_loss(&model.valid(), val, self.config, symmetries, &self.device)
            })
            .transpose()
    }

    /// With `iterative.start_margin`: ends when the validation ADD(-S) of the explicit pose is
    /// below it (DenseFusion's `refine_margin`).
    fn stop_early(&self, model: &DualPoseNet) -> Result<Option<String>> {
        let Some((margin, set)) = &self.margin else {
            return Ok(None);
        };
        let add = set.first_stage_add(&model.valid(), &self.device)?;
        Ok((add < *margin).then(|| {
            format!(
                "first stage: validation ADD(-S) {:.2} cm is below iterative.start_margin {:.2} cm: the second stage takes over",
                100.0 * add,
                100.0 * margin
            )
        }))
    }

    fn state_json(&self, header: CheckpointHeader) -> Result<String> {
        let state = TrainerState {
            step: header.step,
            sampler: header.sampler,
            model: self.model_config.clone(),
            checksums: header.checksums,
        };
        Ok(serde_json::to_string_pretty(&state)?)
    }
}

/// Stacks `records` into a batch on `device`, with their symmetry targets when `symmetries`
/// is given (the invariant loss).
fn stack_with_symmetry(
    records: Vec<dualpose_data::cache::Record>,
    indices: Vec<usize>,
    symmetries: Option<&SymmetryTable>,
    device: &Device,
) -> std::result::Result<TrainingBatch, dualpose_data::DataError> {
    let symmetry = symmetries.map(|table| table.targets(&records, device));
    let mut batch = PoseBatcher.stack(records, indices, device)?;
    batch.symmetry = symmetry;
    Ok(batch)
}

/// The first stage's loss of `batch`: the invariant loss when the batch has symmetry targets,
/// else the usual one.
fn batch_loss(model: &DualPoseNet, batch: &TrainingBatch, config: &Config) -> LossTerms {
    let o = &config.optim;
    let TrainingBatch { input, targets, .. } = batch;
    let out = model.forward(input.clone());
    let points = input.points.clone();
    match &batch.symmetry {
        Some(symmetry) => invariant_training_loss(
            &out,
            targets,
            symmetry,
            points,
            o.training_loss(),
            o.lambda_implicit,
        ),
        None => training_loss(&out, targets, points, o.training_loss(), o.lambda_implicit),
    }
}

/// Mean total loss over the validation cache (batches of the training size, no gradients),
/// with the training loss (the invariant one when `symmetries` is given).
pub(crate) fn validation_loss(
    model: &DualPoseNet,
    dataset: &CacheDataset,
    config: &Config,
    symmetries: Option<&SymmetryTable>,
    device: &Device,
) -> Result<f64> {
    dataset.mean_loss(config.data.batch_size, |records, indices| {
        let batch = stack_with_symmetry(records, indices, symmetries, device)?;
        Ok(scalar(batch_loss(model, &batch, config).total))
    })
}
