//! What a training stage is: the part of a run that differs between DualPoseNet's first stage,
//! the iterative second stage, or any other model trained on the caches. A stage owns its
//! module, the loss of a batch with its named terms, its validation, its step range and
//! learning-rate schedule, and its checkpoint payload; the loop in [`crate::run`] owns
//! everything else (the lock, resume, the optimiser, the loader, logging, throughput,
//! checkpointing with the finiteness check, and the stop rules).
//!
//! A new stage is one `impl Stage` over its own batch type (an `impl StageBatch` made from cache
//! records by its [`MakeBatch`]): `tests/stage.rs` trains a linear model on cache records
//! through the same loop and resumes it exactly; VI-Net's stage trains on maps it builds from
//! the records' points.

use std::collections::BTreeMap;
use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use dualpose_data::DataError;
use dualpose_data::cache::Record;
use dualpose_data::loader::{BatchRng, SamplerState};
use dualpose_model::optim::{AdamSettings, Placement};
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::schedule::Schedule;

/// The loss of one batch, as a stage computes it: tensors, from which the loop derives the
/// logged values.
pub struct StepLoss {
    /// The scalar to differentiate `[1]`, on the module's (autodiff) device.
    pub total: Tensor<1>,
    /// The named terms `[1]`, in the order of [`StageFacts::terms`].
    pub terms: Vec<(String, Tensor<1>)>,
}

/// The value of a one-element loss tensor.
pub(crate) fn scalar(t: Tensor<1>) -> f64 {
    f64::from(t.into_scalar::<f32>())
}

/// What the loop needs to know about a stage, fixed for its whole training.
#[derive(Debug, Clone, PartialEq)]
pub struct StageFacts {
    /// How notes and errors name the stage ("first stage", "second stage").
    pub label: String,
    /// The stage's folder inside the run folder (`""` for the run folder itself): its
    /// `log.jsonl`, `checkpoints/` and `plots/` live there.
    pub folder: String,
    /// The configuration key of its learning rate, for the advice on a non-finite loss.
    pub lr_key: String,
    /// The names of the loss terms, as log keys (never `step`, `loss`, `lr`, `samples_per_s` or
    /// `val_loss`).
    pub terms: Vec<String>,
    /// The logged loss: the total, or the mean of the terms.
    pub logged: Logged,
    /// The step the stage's own step count starts from (its schedule's step 0).
    pub first_step: usize,
    /// The step the stage trains to.
    pub last_step: usize,
    /// The learning rate over the stage's own steps.
    pub schedule: Schedule,
    /// Adam's settings.
    pub adam: AdamSettings,
    /// Which Adam runs.
    pub placement: Placement,
    /// Whether the stage can train over several devices (data-parallel replicas); a stage that
    /// cannot trains on the first.
    pub data_parallel: bool,
}

impl StageFacts {
    /// A model's own training in the run folder itself: `[optim]`'s schedule and Adam from step
    /// 0 to `last_step`, its total logged as the loss, data-parallel.
    pub fn first_stage(
        label: &str,
        terms: &[&str],
        last_step: usize,
        optim: &crate::config::OptimSection,
    ) -> Self {
        let (adam, placement) = optim.adam();
        Self {
            label: label.into(),
            folder: String::new(),
            lr_key: "optim.lr".into(),
            terms: terms.iter().map(|t| t.to_string()).collect(),
            logged: Logged::Total,
            first_step: 0,
            last_step,
            schedule: Schedule::of(optim),
            adam,
            placement,
            data_parallel: true,
        }
    }
}

/// Which value a stage's log calls its loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Logged {
    /// The differentiated total.
    Total,
    /// The mean of the terms (the second stage: the mean ADD over its iterations).
    MeanOfTerms,
}

/// A batch a stage trains on: what the loop and the data-parallel split need of it.
pub trait StageBatch: Sized + Send + 'static {
    /// Instances in the batch.
    fn len(&self) -> usize;
    /// Whether the batch holds no instance.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The record indices (over the concatenated caches) it came from.
    fn indices(&self) -> &[usize];
    /// The batch in `parts` consecutive shares of equal size; a batch that does not split
    /// evenly is an error.
    fn split(&self, parts: usize) -> std::result::Result<Vec<Self>, String>;
    /// The batch on `device`.
    fn moved_to(self, device: &Device) -> Self;
}

/// Makes a stage's batch from records (their indices, and the batch's augmentation draws, which
/// depend on the data order alone, so a resumed run draws the same) on the loader's thread.
pub type MakeBatch<B> =
    Box<dyn Fn(Vec<Record>, Vec<usize>, &mut BatchRng) -> std::result::Result<B, DataError> + Send>;

/// The fields every stage's `state.json` has: the step, the data order after it and the
/// checksums of `model.bpk` and `optim.bin`. A stage's own state adds its configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointHeader {
    /// Steps completed (counted over the whole run).
    pub step: usize,
    /// Data order after those steps.
    pub sampler: SamplerState,
    /// XXH3-64 of the checkpoint's files by name (none in checkpoints older than checksums).
    #[serde(default)]
    pub checksums: BTreeMap<String, String>,
}

/// Where a stage starts when it has no checkpoint of its own.
pub struct Fresh<M> {
    /// The new module on the stage's device.
    pub module: M,
    /// The step it starts after (0 for a first stage).
    pub step: usize,
    /// The data order it starts from.
    pub sampler: SamplerState,
}

impl<M> Fresh<M> {
    /// A first stage's start: step 0, the data order of `seed` from its beginning.
    pub fn at_start(module: M, seed: u64) -> Self {
        Self {
            module,
            step: 0,
            sampler: SamplerState {
                seed,
                epoch: 0,
                position: 0,
            },
        }
    }
}

/// The size of each of `parts` equal shares of a batch of `len`; a batch that does not split
/// evenly is an error.
pub fn share_size(len: usize, parts: usize) -> std::result::Result<usize, String> {
    if !crate::config::splits_evenly(len, parts) {
        return Err(format!(
            "a batch of {len} does not split evenly over {parts} devices"
        ));
    }
    Ok(len / parts)
}

/// One stage of a training run (see the module documentation).
pub trait Stage: Sync {
    /// The module the stage optimises, on an autodiff device.
    type Module: Module + Send;
    /// The batches it trains on.
    type Batch: StageBatch;

    /// The stage's fixed facts.
    fn facts(&self) -> StageFacts;
    /// The device whose autodiff version holds the module (the optimiser's device).
    fn device(&self) -> &Device;
    /// How the loader makes the stage's batches.
    fn batcher(&self) -> MakeBatch<Self::Batch>;
    /// A new module and where it starts.
    fn fresh(&self) -> Result<Fresh<Self::Module>>;
    /// The module to load the checkpoint `dir` into (its initial values are replaced), after
    /// checking that the checkpoint's `state.json` (`state`, read once by the loop) belongs to
    /// this stage's configuration. The loop verifies and loads the weights, the optimiser state
    /// and the data order ([`CheckpointHeader`]).
    fn module_for(&self, dir: &Path, state: serde_json::Value) -> Result<Self::Module>;
    /// The loss of `batch` (on the module's device).
    fn loss(&self, module: &Self::Module, batch: &Self::Batch) -> Result<StepLoss>;
    /// The validation loss, when the stage has a validation split.
    fn validate(&self, _module: &Self::Module) -> Result<Option<f64>> {
        Ok(None)
    }
    /// At a validation step, whether the stage ends here, before its last step, and the note
    /// that says why.
    fn stop_early(&self, _module: &Self::Module) -> Result<Option<String>> {
        Ok(None)
    }
    /// The text of the checkpoint's `state.json`: `header` and the stage's configuration.
    fn state_json(&self, header: CheckpointHeader) -> Result<String>;
    /// What the start-of-stage note says about the stage besides the common facts.
    fn describe(&self) -> String {
        String::new()
    }
}
