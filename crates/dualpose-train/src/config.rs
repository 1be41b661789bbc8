//! The TOML configuration of training, preparation, evaluation and inference, with `--set`
//! overrides. Unknown keys and invalid values are errors that name the key; every dataset
//! section is tagged by `kind` (`nocs` when absent) and takes exactly its own keys.

use std::path::{Path, PathBuf};

use dualpose_data::loader::Augment;
use dualpose_data::nocs::Style;
use dualpose_data::prepare::PoseSource;
use dualpose_geometry::datasets::{Dataset, Level};
use dualpose_geometry::iou::IouMode;
use dualpose_model::infer::InferConfig;
use dualpose_model::iterative::ResidualRefinerConfig;
use dualpose_model::loss::{Loss, LossKind};
use dualpose_model::optim::{AdamForm, AdamSettings, Placement};
use dualpose_model::refine::RefineConfig;
use dualpose_model::vinet::pointnet::TsNetConfig;
use dualpose_model::{DualPoseNetConfig, ObjectInput, VINetConfig};
use serde::{Deserialize, Serialize};

use crate::error::{Context, Result, TrainError, fail};
use crate::schedule::ScheduleKind;

mod datasets;
mod model;
mod sets;
mod stages;

pub use datasets::*;
pub use model::*;
pub use sets::*;
pub use stages::*;

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Datasets, caches and batching.
    #[serde(default)]
    pub data: DataSection,
    /// The network, resolved when the file is read from `[model]`: its `kind` (`dualposenet`,
    /// the default, or `vinet`), a preset (`paper`, the default, or `small`), for DualPoseNet
    /// a Table 1 `variant`, and any field of the kind's configuration over them.
    #[serde(default)]
    pub model: ModelConfig,
    /// Optimisation.
    #[serde(default)]
    pub optim: OptimSection,
    /// Where training runs.
    #[serde(default)]
    pub train: TrainSection,
    /// Checkpointing.
    #[serde(default)]
    pub checkpoint: CheckpointSection,
    /// Logging.
    #[serde(default)]
    pub log: LogSection,
    /// Evaluation.
    #[serde(default)]
    pub eval: EvalSection,
    /// Test-time refinement.
    #[serde(default)]
    pub refine: RefineConfig,
    /// Inference.
    #[serde(default)]
    pub infer: InferConfig,
    /// DualPoseNet (Iterative), the second stage.
    #[serde(default)]
    pub iterative: IterativeSection,
    /// VI-Net's training settings (with `[model] kind = "vinet"`).
    #[serde(default)]
    pub vinet: VINetSection,
}

impl Config {
    /// Reads `path`, applies the `--set` assignments, and validates.
    pub fn load(path: &Path, sets: &[String]) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the config {}", path.display()))?;
        Self::parse(&text, sets).with_context(|| format!("in the config {}", path.display()))
    }

    /// Parses TOML text with overrides and validates.
    pub fn parse(text: &str, sets: &[String]) -> Result<Self> {
        let mut table: toml::Table = toml::from_str(text)
            .map_err(|e| TrainError::config("", format!("invalid TOML: {e}")))?;
        for assignment in sets {
            apply_set(&mut table, assignment)?;
        }
        check_dataset_sections(&mut table)?;
        resolve_model_section(&mut table)?;
        resolve_ts_section(&mut table)?;
        let mut config: Config = table
            .try_into()
            .map_err(|e| TrainError::config("", format!("invalid configuration: {e}")))?;
        config.data.resolve_roots()?;
        config.validate()?;
        Ok(config)
    }

    /// Checks values and the model section.
    pub fn validate(&self) -> Result<()> {
        let d = &self.data;
        if d.batch_size == 0 {
            fail!(Config["data.batch_size"]; "data.batch_size must be at least 1");
        }
        if d.shard_records == 0 {
            fail!(Config["data.shard_records"]; "data.shard_records must be at least 1");
        }
        if !d.shares.is_empty() {
            let total: f64 = d.shares.iter().sum();
            let positive = d.shares.iter().all(|s| s.is_finite() && *s > 0.0);
            if d.shares.len() != d.train.len() || !positive || (total - 1.0).abs() > 1e-6 {
                fail!(Config["data.shares"];
                    "data.shares = {:?}: one positive share per [[data.train]] source ({} of them), summing to 1",
                    d.shares,
                    d.train.len()
                );
            }
        }
        if let Err(message) = d.max_skipped.validate() {
            fail!(Config["data.max_skipped"]; "{message}");
        }
        if d.synthesize.as_ref().is_some_and(|s| s.images == 0) {
            fail!(Config["data.synthesize.images"]; "data.synthesize.images must be at least 1");
        }
        let replicas = self.train.devices.len();
        if replicas > 1 && !splits_evenly(d.batch_size, replicas) {
            fail!(Config["data.batch_size"];
                "data.batch_size = {} does not split evenly over the {replicas} devices of train.devices",
                d.batch_size
            );
        }
        if [d.augment.point_jitter, d.augment.colour_jitter]
            .iter()
            .any(|v| !v.is_finite() || *v < 0.0)
        {
            fail!(Config["data.augment"]; "data.augment values must be >= 0");
        }
        let o = &self.optim;
        let positive = [
            ("optim.lr", o.lr),
            ("optim.eps", o.eps),
            ("optim.lr_decay_rate", o.lr_decay_rate),
            ("optim.huber_delta", o.huber_delta),
        ];
        for (key, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                fail!(Config[key]; "{key} = {v} must be a positive number");
            }
        }
        if !(o.lr_floor.is_finite() && o.lr_floor >= 0.0)
            || o.betas.iter().any(|b| !(0.0..1.0).contains(b))
        {
            fail!(Config["optim"]; "optim.lr_floor must be >= 0 and optim.betas in [0, 1)");
        }
        if !(o.warmup_factor.is_finite() && (0.0..=1.0).contains(&o.warmup_factor)) {
            fail!(Config["optim.warmup_factor"]; "optim.warmup_factor = {} must be in [0, 1]", o.warmup_factor);
        }
        if !(o.lambda_implicit.is_finite() && o.lambda_implicit >= 0.0) {
            fail!(Config["optim.lambda_implicit"]; "optim.lambda_implicit must be >= 0");
        }
        if self.checkpoint.every == 0 || self.checkpoint.keep == 0 {
            fail!(Config["checkpoint"]; "checkpoint.every and checkpoint.keep must be at least 1");
        }
        if self.log.every == 0 {
            fail!(Config["log.every"]; "log.every must be at least 1");
        }
        self.validate_vinet()?;
        self.validate_iterative()
    }

    /// Checks `[vinet]`, and that VI-Net trains on NOCS sources without a second stage.
    fn validate_vinet(&self) -> Result<()> {
        let v = &self.vinet;
        if v.points == 0 {
            fail!(Config["vinet.points"]; "vinet.points must be at least 1");
        }
        let [low, high] = v.scale_noise;
        let non_negative = |x: f64| x.is_finite() && x >= 0.0;
        let valid = non_negative(v.viewpoint_weight)
            && non_negative(v.translation_noise)
            && (0.0..=180.0).contains(&v.rotation_degrees)
            && low.is_finite()
            && high.is_finite()
            && 0.0 < low
            && low <= high;
        if !valid {
            fail!(Config["vinet"];
                "[vinet]: viewpoint_weight and translation_noise must be >= 0, rotation_degrees in [0, 180], scale_noise = [low, high] with 0 < low <= high"
            );
        }
        if let ModelConfig::VINet(_) = self.model {
            let first = v.ts.network.centres.first().copied().unwrap_or(0);
            if v.ts.enabled && v.points < first {
                fail!(Config["vinet.points"];
                    "vinet.points = {} is fewer than the {first} centres of the translation-and-size network's first level (vinet.ts.centres)",
                    v.points
                );
            }
            if self.iterative.enabled {
                fail!(Config["iterative.enabled"]; "[iterative] is DualPoseNet's second stage: disable it for [model] kind = \"vinet\"");
            }
            if self
                .data
                .train
                .iter()
                .any(|s| s.dataset().level() != Level::Category)
            {
                fail!(Config["model.kind"]; "[model] kind = \"vinet\" trains on NOCS sources (category level) only");
            }
        }
        Ok(())
    }

    /// Checks `[iterative]` (only when enabled).
    fn validate_iterative(&self) -> Result<()> {
        let it = &self.iterative;
        if !it.enabled {
            return Ok(());
        }
        if it.start == 0 || it.start >= self.optim.max_steps {
            fail!(Config["iterative.start"];
                "iterative.start = {} must be a first-stage step between 1 and optim.max_steps - 1 ({}): the first stage trains steps 0..start, the second start..max_steps",
                it.start,
                self.optim.max_steps.saturating_sub(1)
            );
        }
        for (key, value, most) in [
            ("perturb_degrees", it.perturb_degrees, 180.0),
            ("perturb_translation", it.perturb_translation, 1.0),
        ] {
            if !(0.0..=most).contains(&value) {
                fail!(Config[format!("iterative.{key}")]; "iterative.{key} = {value} must be between 0 and {most}");
            }
        }
        if !(it.start_margin >= 0.0 && it.start_margin.is_finite()) {
            fail!(Config["iterative.start_margin"]; "iterative.start_margin = {} must be a distance in metres, 0 or more", it.start_margin);
        }
        if it.start_margin > 0.0 && self.data.val.is_none() {
            fail!(Config["iterative.start_margin"]; "iterative.start_margin = {} starts the second stage by the validation ADD, and the configuration has no [data.val]", it.start_margin);
        }
        if it.iterations == 0 || it.loss_points == 0 || it.test_iterations == Some(0) {
            fail!(Config["iterative"]; "iterative.iterations, iterative.test_iterations and iterative.loss_points must be at least 1");
        }
        if it.model_points == Some(0) {
            fail!(Config["iterative.model_points"]; "iterative.model_points = 0: draw at least 1 model point, or leave it unset for the 500 of models.json");
        }
        if !(it.lr > 0.0 && it.lr.is_finite()) {
            fail!(Config["iterative.lr"]; "iterative.lr = {} must be a positive number", it.lr);
        }
        self.iterative_config()?;
        Ok(())
    }

    /// The steps the first stage trains: `iterative.start` with the second stage enabled,
    /// else `optim.max_steps`.
    pub fn first_stage_steps(&self) -> usize {
        if self.iterative.enabled {
            self.iterative.start
        } else {
            self.optim.max_steps
        }
    }

    /// The second stage's network configuration (its feature width is the first stage's).
    pub fn iterative_config(&self) -> Result<ResidualRefinerConfig> {
        let config = ResidualRefinerConfig {
            feature_dim: self.model_config()?.feature_dim(),
            point_widths: self.iterative.point_widths.clone(),
            head_widths: self.iterative.head_widths.clone(),
        };
        config
            .check()
            .map_err(|e| TrainError::config("iterative", format!("[iterative]: {e}")))?;
        Ok(config)
    }

    /// The network configuration: `model.preset` (`paper` or `small`, default paper), then
    /// `model.variant` (`full`, `no_implicit`, `early_fusion`, `late_fusion`), then any
    /// `DualPoseNetConfig` field.
    ///
    /// For another `[model] kind` an error: the caller handles DualPoseNet only.
    ///
    /// With an object input (`model.object_input`), `model.objects` left at 0 becomes the
    /// training dataset's largest label plus one (the network reads label values as indices);
    /// category-level sources, or a count below that, are errors naming the key.
    pub fn model_config(&self) -> Result<DualPoseNetConfig> {
        match &self.model {
            ModelConfig::DualPoseNet(config) => self.with_object_count(config.clone()),
            other => fail!(Config["model.kind"];
                "[model] kind = \"{}\": this handles DualPoseNet (kind = \"dualposenet\") only",
                other.kind()
            ),
        }
    }

    /// `config` with its object count resolved from the training sources (see
    /// [`Self::model_config`]).
    fn with_object_count(&self, mut config: DualPoseNetConfig) -> Result<DualPoseNetConfig> {
        if config.object_input == ObjectInput::None {
            return Ok(config);
        }
        let dataset = self.training_dataset()?;
        if dataset.level() != Level::Instance {
            fail!(Config["model.object_input"];
                "model.object_input = {:?} conditions on the object index of instance-level data (YCB-Video, LineMOD); data.train is {}",
                config.object_input,
                dataset.title()
            );
        }
        let needed = dataset
            .labels()
            .iter()
            .map(|(label, _)| usize::from(*label) + 1)
            .max()
            .unwrap_or(1);
        match config.objects {
            0 => config.objects = needed,
            n if n < needed => fail!(Config["model.objects"];
                "model.objects = {n}: {} labels go up to {}, so the object input needs at least {needed} (or 0 to take it from the dataset)",
                dataset.title(),
                needed - 1
            ),
            _ => {}
        }
        Ok(config)
    }

    /// The dataset of the training sources (NOCS when there are none); sources of different
    /// datasets are an error naming `data.train`.
    pub fn training_dataset(&self) -> Result<Dataset> {
        let mut found = None;
        for source in &self.data.train {
            let dataset = source.dataset();
            if found.is_some_and(|d| d != dataset) {
                fail!(Config["data.train"];
                    "data.train mixes datasets ({} and {}); the object symmetries and the object input are per dataset",
                    found.map_or("", |d: Dataset| d.title()),
                    dataset.title()
                );
            }
            found = Some(dataset);
        }
        Ok(found.unwrap_or(Dataset::Nocs))
    }

    /// The grid and points per record of the caches the model trains on: DualPoseNet's
    /// `model.grid` and `model.n_points`, VI-Net's grid and `vinet.points`.
    pub fn cache_shape(&self) -> (usize, usize) {
        match &self.model {
            ModelConfig::DualPoseNet(m) => (m.grid, m.n_points),
            ModelConfig::VINet(m) => (m.grid, self.vinet.points),
        }
    }

    /// The resolved configuration as TOML (the model section expanded to every field).
    pub fn resolved_toml(&self) -> Result<String> {
        toml::to_string_pretty(self)
            .map_err(|e| TrainError::config("", format!("writing the resolved configuration: {e}")))
    }

    /// Threads for preparation.
    pub fn workers(&self) -> usize {
        if self.data.workers == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            self.data.workers
        }
    }

    /// The outlier-filtered inference settings of `[infer]`.
    pub fn infer_config(&self) -> InferConfig {
        self.infer
    }

    /// The refinement settings of `[refine]` for the checkpoint `dir`, with the loss it was
    /// trained with ([`crate::checkpoint::training_loss`]; this configuration's `optim.loss`
    /// when the checkpoint has no run folder `config.toml`).
    pub fn checkpoint_refine_config(&self, dir: &Path) -> Result<RefineConfig> {
        let loss = crate::checkpoint::training_loss(dir, self.optim.training_loss())?;
        Ok(self.refine_config(loss))
    }

    /// The refinement settings of `[refine]`, with `loss` (a checkpoint's training loss).
    pub fn refine_config(&self, loss: Loss) -> RefineConfig {
        RefineConfig {
            loss,
            ..self.refine
        }
    }
}

/// Whether a batch of `len` splits into `parts` equal shares (the one rule for data-parallel
/// batches: the configuration, the run and the batches check it).
pub(crate) fn splits_evenly(len: usize, parts: usize) -> bool {
    parts > 0 && len.is_multiple_of(parts)
}

#[cfg(test)]
mod tests;
