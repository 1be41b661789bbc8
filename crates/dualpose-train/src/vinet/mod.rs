//! VI-Net's training: its rotation network (`dualpose_model::vinet`) trained on maps made from
//! the cache records' points ([`batch`], with the official augmentation and colour handling of
//! [`colour`]), then its translation-and-size network ([`ts`], in the run folder's `ts/`), each
//! a stage of the one loop; `state.json` records the model's kind and configuration.
//! [`estimate`] predicts poses with both, [`predict`] VI-Net's rotation on another model's
//! translation and size.

pub mod batch;
pub mod colour;
pub mod estimate;
pub mod predict;
pub mod ts;

use std::path::Path;

use burn::module::Module;
use burn::tensor::Device;
use dualpose_model::vinet::loss::vinet_loss;
use dualpose_model::vinet::{VINet, VINetConfig};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::batch::CacheDataset;
use crate::checkpoint;
use crate::config::{Config, ModelConfig, VINetSection};
use crate::error::{Context, Result, fail};
use crate::stage::{CheckpointHeader, Fresh, MakeBatch, Stage, StageFacts, StepLoss, scalar};
use batch::{SyntheticRecords, VINetBatch, VINetBatcher};

/// The `kind` a VI-Net checkpoint's `state.json` records.
pub const KIND: &str = "vinet";

/// The loss terms VI-Net's log writes.
const TERMS: [&str; 3] = ["loss_azimuth", "loss_colatitude", "loss_rotation"];

/// The `state.json` of a checkpoint of one of VI-Net's networks: the header, the network's
/// `kind` and its configuration `C`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NetworkState<C> {
    /// Step, data order and checksums.
    #[serde(flatten)]
    pub header: CheckpointHeader,
    /// The network's kind (`"vinet"` or `"vinet-ts"`).
    pub kind: String,
    /// The network.
    pub model: C,
}

/// A VI-Net rotation checkpoint's `state.json`.
pub type VINetState = NetworkState<VINetConfig>;

impl<C: serde::de::DeserializeOwned + PartialEq> NetworkState<C> {
    /// The state parsed from `state` (the checkpoint `dir`'s `state.json`), after checking that
    /// it is a `kind` checkpoint of the network `expected`: what a resumed stage needs
    /// (`section` names the configuration that differs).
    pub(crate) fn check(
        dir: &Path,
        state: serde_json::Value,
        kind: &str,
        expected: &C,
        section: &str,
    ) -> Result<Self> {
        let state: Self = checkpoint::state_from(dir, state)?;
        if state.kind != kind || &state.model != expected {
            fail!(Incompatible[dir];
                "the checkpoint {} holds another network than {section} (a resumed run keeps its network)",
                dir.display()
            );
        }
        Ok(state)
    }

    /// The `state.json` text of a `kind` checkpoint of `model` after `header`.
    pub(crate) fn json(header: CheckpointHeader, kind: &str, model: &C) -> Result<String>
    where
        C: Serialize + Clone,
    {
        Ok(serde_json::to_string_pretty(&NetworkState {
            header,
            kind: kind.into(),
            model: model.clone(),
        })?)
    }
}

/// Loads the checkpoint `dir` of VI-Net's network of `kind` (`what` names it in the error
/// for another kind) with `build`, after verifying its weights.
pub(crate) fn load_network<C, M>(
    dir: &Path,
    kind: &str,
    what: &str,
    build: impl FnOnce(&C) -> std::result::Result<M, dualpose_model::ModelError>,
) -> Result<(M, NetworkState<C>)>
where
    C: serde::de::DeserializeOwned,
    M: Module,
{
    // The kind is checked before the rest is parsed: another network's state has other fields.
    let value: serde_json::Value = checkpoint::read_state_as(dir)?;
    let found = checkpoint::kind_of(&value);
    if found != kind {
        fail!(Incompatible[dir];
            "{} holds a {found} checkpoint, not {what}",
            dir.display()
        );
    }
    let state: NetworkState<C> = checkpoint::state_from(dir, value)?;
    let model = dualpose_model::init_for_loading(|| build(&state.model))
        .context("building the network of the checkpoint")?;
    let model = checkpoint::load_weights(dir, &state.header.checksums, model)?;
    Ok((model, state))
}

/// Loads a VI-Net checkpoint onto `device`, after verifying its weights.
pub fn load_vinet(dir: &Path, device: &Device) -> Result<(VINet, VINetState)> {
    load_network(dir, KIND, "VI-Net", |c: &VINetConfig| c.init(device))
}

/// VI-Net's rotation network trained from `[model]`, `[vinet]` and `[optim]`.
pub struct VINetStage<'a> {
    config: &'a Config,
    model_config: VINetConfig,
    device: Device,
    val_set: Option<CacheDataset>,
    synthetic: SyntheticRecords,
}

impl<'a> VINetStage<'a> {
    /// The stage of `config` (whose `[model]` is VI-Net's) on `device`, validating on
    /// `val_set`; `synthetic` says which training records are CAMERA-style.
    pub fn new(
        config: &'a Config,
        device: &Device,
        val_set: Option<CacheDataset>,
        synthetic: SyntheticRecords,
    ) -> Result<Self> {
        let ModelConfig::VINet(model_config) = &config.model else {
            fail!(Config["model.kind"]; "the VI-Net stage needs [model] kind = \"vinet\"");
        };
        Ok(Self {
            config,
            model_config: model_config.clone(),
            device: device.clone(),
            val_set,
            synthetic,
        })
    }

    fn batcher_with(&self, settings: VINetSection) -> VINetBatcher {
        VINetBatcher {
            grid: self.model_config.grid,
            settings,
            synthetic: self.synthetic.clone(),
        }
    }

    fn losses(&self, model: &VINet, batch: &VINetBatch, train: bool) -> StepLoss {
        let bins = train.then_some(batch.bins.as_slice());
        let out = model.forward(batch.input.clone(), bins);
        let l = vinet_loss(&out, &batch.targets, self.config.vinet.viewpoint_weight);
        StepLoss {
            total: l.total,
            terms: TERMS
                .iter()
                .map(|n| n.to_string())
                .zip([l.azimuth, l.colatitude, l.rotation])
                .collect(),
        }
    }
}

impl Stage for VINetStage<'_> {
    type Module = VINet;
    type Batch = VINetBatch;

    fn facts(&self) -> StageFacts {
        StageFacts::first_stage(
            "VI-Net",
            &TERMS,
            self.config.optim.max_steps,
            &self.config.optim,
        )
    }

    fn device(&self) -> &Device {
        &self.device
    }

    /// Batches on the autodiff device, so that the first batch norm trains on batch statistics.
    fn batcher(&self) -> MakeBatch<VINetBatch> {
        let batcher = self.batcher_with(self.config.vinet.clone());
        let device = self.device.clone().autodiff();
        Box::new(move |records, indices, rng| batcher.batch(&records, indices, rng, &device))
    }

    fn fresh(&self) -> Result<Fresh<VINet>> {
        let seed = self.config.optim.seed;
        let module = self
            .model_config
            .init_seeded(seed, &self.device.clone().autodiff())
            .context("building VI-Net")?;
        Ok(Fresh::at_start(module, seed))
    }

    fn module_for(&self, dir: &Path, state: serde_json::Value) -> Result<VINet> {
        VINetState::check(dir, state, KIND, &self.model_config, "[model]")?;
        let device = self.device.clone().autodiff();
        dualpose_model::init_for_loading(|| self.model_config.init(&device))
            .context("building VI-Net")
    }

    fn loss(&self, model: &VINet, batch: &VINetBatch) -> Result<StepLoss> {
        Ok(self.losses(model, batch, true))
    }

    /// The mean loss over `[data.val]` in evaluation mode (running statistics, the predicted
    /// bins), on maps made without augmentation.
    fn validate(&self, model: &VINet) -> Result<Option<f64>> {
        let Some(val) = &self.val_set else {
            return Ok(None);
        };
        let plain = VINetSection {
            translation_noise: 0.0,
            scale_noise: [1.0, 1.0],
            rotation_degrees: 0.0,
            colour_augment: false,
            ..self.config.vinet.clone()
        };
        let batcher = self.batcher_with(plain);
        let model = model.valid();
        let mut rng = dualpose_data::loader::BatchRng::seed_from_u64(0);
        let loss = val.mean_loss(self.config.data.batch_size, |records, indices| {
            let batch = batcher.batch(&records, indices, &mut rng, &self.device)?;
            Ok(scalar(self.losses(&model, &batch, false).total))
        })?;
        Ok(Some(loss))
    }

    fn state_json(&self, header: CheckpointHeader) -> Result<String> {
        VINetState::json(header, KIND, &self.model_config)
    }

    fn describe(&self) -> String {
        let v = &self.config.vinet;
        format!(
            "{} x {} maps of {} points, viewpoint weight {}",
            self.model_config.grid, self.model_config.grid, v.points, v.viewpoint_weight
        )
    }
}
