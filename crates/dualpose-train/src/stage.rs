//! What a training stage is: the part of a run that differs between DualPoseNet's first stage,
//! the iterative second stage, or any other model trained on the caches. A stage owns its
//! module, the loss of a batch with its named terms, its validation, its step range and
//! learning-rate schedule, and its checkpoint payload; the loop in [`crate::run`] owns
//! everything else (the lock, resume, the optimiser, the loader, logging, throughput,
//! checkpointing with the finiteness check, and the stop rules).
//!
//! A new stage is one `impl Stage`: `tests/stage.rs` trains a linear model on cache records
//! through the same loop and resumes it exactly.

use std::collections::BTreeMap;
use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use dualpose_data::loader::SamplerState;
use dualpose_model::optim::{AdamSettings, Placement};
use serde::{Deserialize, Serialize};

use crate::batch::TrainingBatch;
use crate::error::Result;
use crate::schedule::Schedule;

/// The loss of one batch, as a stage computes it.
pub struct StepLoss {
    /// The scalar to differentiate `[1]`, on the module's (autodiff) device.
    pub total: Tensor<1>,
    /// The total as the log writes it.
    pub value: f64,
    /// The named terms' values, in the order of [`Stage::term_names`].
    pub terms: Vec<f64>,
}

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

/// One stage of a training run (see the module documentation).
pub trait Stage: Sync {
    /// The module the stage optimises, on an autodiff device.
    type Module: Module + Send;

    /// How notes and errors name the stage ("first stage", "second stage").
    fn label(&self) -> &str;
    /// The stage's folder inside the run folder (`""` for the run folder itself): its
    /// `log.jsonl`, `checkpoints/` and `plots/` live there.
    fn folder(&self) -> &str;
    /// The configuration key of its learning rate, for the advice on a non-finite loss.
    fn lr_key(&self) -> &str;
    /// The names of the loss terms, as log keys (never `step`, `loss`, `lr`,
    /// `samples_per_s` or `val_loss`).
    fn term_names(&self) -> Vec<String>;
    /// The step the stage trains to.
    fn last_step(&self) -> usize;
    /// The step the stage's own step count starts from (its schedule's step 0).
    fn first_step(&self) -> usize;
    /// The learning rate over the stage's own steps.
    fn schedule(&self) -> Schedule;
    /// Adam's settings and placement.
    fn adam(&self) -> (AdamSettings, Placement);
    /// The device whose autodiff version holds the module (the optimiser's device).
    fn device(&self) -> &Device;
    /// The device batches are loaded onto.
    fn batch_device(&self) -> Device;
    /// Whether the stage can train over several devices (data-parallel replicas); a stage that
    /// cannot trains on the first.
    fn data_parallel(&self) -> bool {
        false
    }
    /// A new module and where it starts.
    fn fresh(&self) -> Result<Fresh<Self::Module>>;
    /// The module of the checkpoint `dir` (verified), after checking that it belongs to this
    /// stage's configuration.
    fn load(&self, dir: &Path) -> Result<Self::Module>;
    /// The loss of `batch` (on the module's device).
    fn loss(&self, module: &Self::Module, batch: &TrainingBatch) -> Result<StepLoss>;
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
