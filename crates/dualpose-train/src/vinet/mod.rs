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

use burn::data::dataset::Dataset;
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use dualpose_model::vinet::loss::vinet_loss;
use dualpose_model::vinet::{VINet, VINetConfig};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::batch::CacheDataset;
use crate::checkpoint;
use crate::config::{Config, ModelConfig, VINetSection};
use crate::error::{Context, Result, fail};
use crate::stage::{CheckpointHeader, Fresh, MakeBatch, Stage, StageFacts, StepLoss};
use batch::{SyntheticRecords, VINetBatch, VINetBatcher};

/// The `kind` a VI-Net checkpoint's `state.json` records.
pub const KIND: &str = "vinet";

/// The loss terms VI-Net's log writes.
const TERMS: [&str; 3] = ["loss_azimuth", "loss_colatitude", "loss_rotation"];

/// A VI-Net checkpoint's `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VINetState {
    /// Step, data order and checksums.
    #[serde(flatten)]
    pub header: CheckpointHeader,
    /// The model's kind, [`KIND`].
    pub kind: String,
    /// The network.
    pub model: VINetConfig,
}

/// Loads a VI-Net checkpoint onto `device`, after verifying its weights.
pub fn load_vinet(dir: &Path, device: &Device) -> Result<(VINet, VINetState)> {
    let state: VINetState = checkpoint::read_state_as(dir)?;
    if state.kind != KIND {
        fail!(
            "{} holds a {} checkpoint, not VI-Net",
            dir.display(),
            state.kind
        );
    }
    let model = state
        .model
        .init(device)
        .context("building the network of the checkpoint")?;
    let model = checkpoint::load_weights(dir, &state.header.checksums, model)?;
    Ok((model, state))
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
            fail!(Config; "the VI-Net stage needs [model] kind = \"vinet\"");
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

fn scalar(t: Tensor<1>) -> f64 {
    f64::from(t.into_scalar::<f32>())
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
        let state: VINetState = checkpoint::state_from(dir, state)?;
        if state.kind != KIND || state.model != self.model_config {
            fail!(
                "the checkpoint {} holds another network than [model] (a resumed run keeps its network)",
                dir.display()
            );
        }
        self.model_config
            .init(&self.device.clone().autodiff())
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
        let indices: Vec<usize> = (0..val.len()).collect();
        let (mut sum, mut count) = (0.0, 0usize);
        for chunk in indices.chunks(self.config.data.batch_size.max(1)) {
            let records = val.get_many(chunk.to_vec())?;
            let batch = batcher.batch(&records, chunk.to_vec(), &mut rng, &self.device)?;
            sum += scalar(self.losses(&model, &batch, false).total) * chunk.len() as f64;
            count += chunk.len();
        }
        Ok(Some(if count == 0 {
            f64::NAN
        } else {
            sum / count as f64
        }))
    }

    fn state_json(&self, header: CheckpointHeader) -> Result<String> {
        Ok(serde_json::to_string_pretty(&VINetState {
            header,
            kind: KIND.into(),
            model: self.model_config.clone(),
        })?)
    }

    fn describe(&self) -> String {
        let v = &self.config.vinet;
        format!(
            "{} x {} maps of {} points, viewpoint weight {}",
            self.model_config.grid, self.model_config.grid, v.points, v.viewpoint_weight
        )
    }
}
