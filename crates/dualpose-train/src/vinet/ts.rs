//! VI-Net's translation-and-size stage (the official `--mode ts`): its PointNet++ network
//! (`dualpose_model::vinet::pointnet`) trained after the rotation network on the same records,
//! in the run folder's [`FOLDER`], with the official augmentation of `provider/dataset.py`.

use std::path::Path;
use std::sync::Arc;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use dualpose_data::DataError;
use dualpose_data::cache::Record;
use dualpose_data::loader::BatchRng;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_model::vinet::pointnet::{TsInput, TsNet, TsNetConfig, ts_loss};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::batch::{RecordPose, SyntheticRecords, random_turn, record_colours};
use super::colour::standard_normal;
use super::{NetworkState, load_network};
use crate::batch::CacheDataset;
use crate::config::{Config, VINetSection};
use crate::error::{Context, Result};
use crate::stage::{
    CheckpointHeader, Fresh, MakeBatch, Stage, StageBatch, StageFacts, StepLoss, scalar, share_size,
};

/// The stage's folder in the run folder.
pub const FOLDER: &str = "ts";

/// The `kind` its checkpoints' `state.json` records.
pub const KIND: &str = "vinet-ts";

/// The loss terms its log writes.
const TERMS: [&str; 2] = ["loss_translation", "loss_size"];

/// Each point's official jitter: normal with this deviation per axis (metres), clipped to
/// [`POINT_JITTER_CLIP`].
const POINT_JITTER: f32 = 0.001;
const POINT_JITTER_CLIP: f32 = 0.005;

/// A translation-and-size checkpoint's `state.json`.
pub type TsState = NetworkState<TsNetConfig>;

/// Loads a translation-and-size checkpoint onto `device`, after verifying its weights.
pub fn load_ts(dir: &Path, device: &Device) -> Result<(TsNet, TsState)> {
    load_network(
        dir,
        KIND,
        "VI-Net's translation-and-size network",
        |c: &TsNetConfig| c.init(device),
    )
}

/// One instance on the host: its points centred by their mean, colours, category, targets.
#[derive(Debug, Clone)]
pub struct TsInstance {
    /// Points (flipped frame, metres), centred by their mean and moved by the noise.
    pub points: Vec<[f32; 3]>,
    /// Colours in [0, 1].
    pub colours: Vec<[f32; 3]>,
    /// Category (0-based).
    pub class: usize,
    /// The object's centre relative to the points' frame.
    pub translation: [f32; 3],
    /// The box's extents.
    pub size: [f32; 3],
    /// The seed of its heads' dropout masks (drawn with its augmentation, so that a resumed run
    /// and a data-parallel share drop the same units).
    pub dropout_seed: u64,
}

/// A batch on the device, with its instances kept for splitting.
#[derive(Debug, Clone)]
pub struct TsBatch {
    /// The network's input.
    pub input: TsInput,
    /// Target translations `[B, 3]`.
    pub translation: Tensor<2>,
    /// Target sizes `[B, 3]`.
    pub size: Tensor<2>,
    /// The instances.
    pub instances: Arc<Vec<TsInstance>>,
    /// Record indices over the concatenated caches.
    pub indices: Vec<usize>,
    /// The network's configuration (its neighbourhoods).
    pub model: TsNetConfig,
}

impl TsBatch {
    /// The batch of `instances` on `device`, with their dropout masks when `dropout`.
    pub fn new(
        model: &TsNetConfig,
        instances: Vec<TsInstance>,
        indices: Vec<usize>,
        dropout: bool,
        device: &Device,
    ) -> std::result::Result<Self, String> {
        let points: Vec<_> = instances.iter().map(|i| i.points.clone()).collect();
        let colours: Vec<_> = instances.iter().map(|i| i.colours.clone()).collect();
        let classes: Vec<_> = instances.iter().map(|i| i.class).collect();
        let mut input =
            TsInput::new(model, &points, &colours, &classes, device).map_err(|e| e.to_string())?;
        if dropout {
            input = with_dropout(input, model, &instances);
        }
        let b = instances.len();
        let rows = |f: fn(&TsInstance) -> [f32; 3]| {
            let values: Vec<f32> = instances.iter().flat_map(f).collect();
            Tensor::<2>::from_data(TensorData::new(values, [b, 3]), device)
        };
        Ok(Self {
            input,
            translation: rows(|i| i.translation),
            size: rows(|i| i.size),
            instances: Arc::new(instances),
            indices,
            model: model.clone(),
        })
    }
}

/// `input` with its heads' dropout masks, each instance's drawn from its own seed (one stream
/// per head), so that they do not depend on the batch it is in.
fn with_dropout(input: TsInput, model: &TsNetConfig, instances: &[TsInstance]) -> TsInput {
    let n = instances.first().map_or(0, |i| i.points.len()).max(1);
    let mut generators: Vec<[ChaCha8Rng; 2]> = instances
        .iter()
        .map(|i| {
            std::array::from_fn(|head| {
                let mut rng = ChaCha8Rng::seed_from_u64(i.dropout_seed);
                rng.set_stream(head as u64);
                rng
            })
        })
        .collect();
    let p = model.dropout;
    input.with_dropout(model, |row, _, head| {
        generators[row / n][head].random::<f64>() >= p
    })
}

impl StageBatch for TsBatch {
    fn len(&self) -> usize {
        self.indices.len()
    }

    fn indices(&self) -> &[usize] {
        &self.indices
    }

    /// Each share's neighbourhoods are computed again for its own rows.
    fn split(&self, parts: usize) -> std::result::Result<Vec<Self>, String> {
        let size = share_size(self.len(), parts)?;
        let device = self.translation.device();
        (0..parts)
            .map(|r| {
                let range = r * size..(r + 1) * size;
                let instances = self.instances[range.clone()].to_vec();
                let dropout = self.input.dropout.is_some();
                Self::new(
                    &self.model,
                    instances,
                    self.indices[range].to_vec(),
                    dropout,
                    &device,
                )
            })
            .collect()
    }

    fn moved_to(self, device: &Device) -> Self {
        Self {
            input: self.input.to_device(device),
            translation: self.translation.to_device(device),
            size: self.size.to_device(device),
            ..self
        }
    }
}

/// The official `--mode ts` sample of a record (`TrainingDataset._read_data`): the point
/// jitter, the random rotation, the per-axis scale about the object's axes, the points centred
/// by their mean, the translation noise, the colours. With `augment` off only the centring
/// remains. `None` for a record without targets.
pub fn ts_instance(
    record: &Record,
    settings: &VINetSection,
    augment: bool,
    synthetic: bool,
    rng: &mut BatchRng,
) -> Option<TsInstance> {
    let pose = RecordPose::of(record)?;
    let t = pose.translation;
    let mut points: Vec<Vector3<f64>> = record
        .observed
        .points
        .iter()
        .map(|p| {
            let mut p = p.map(f64::from);
            if augment {
                for v in &mut p {
                    let jitter = (POINT_JITTER * standard_normal(rng))
                        .clamp(-POINT_JITTER_CLIP, POINT_JITTER_CLIP);
                    *v += f64::from(jitter);
                }
            }
            Vector3::from(p)
        })
        .collect();
    let (mut translation, mut size) = (t, pose.size);
    if augment {
        let turned = pose.rotation * random_turn(settings.rotation_degrees, rng);
        let [low, high] = settings.scale_noise;
        let factors = Vector3::from_fn(|_, _| rng.random_range(low..=high));
        // Turned in the object's frame (`turned Rᵀ`), then stretched along the turned
        // object's axes (`turned diag(a) turnedᵀ`).
        let carry = turned * Matrix3::from_diagonal(&factors) * pose.rotation.transpose();
        for p in &mut points {
            *p = carry * (*p - t) + t;
        }
        size = size.component_mul(&factors);
    }
    let centre = points.iter().sum::<Vector3<f64>>() / points.len().max(1) as f64;
    translation -= centre;
    let noise = match augment {
        true => {
            let n = settings.translation_noise;
            Vector3::from_fn(|_, _| rng.random_range(-n..=n))
        }
        false => Vector3::zeros(),
    };
    translation += noise;
    let points = points
        .iter()
        .map(|p| {
            let q = p - centre + noise;
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect();
    let colours = record_colours(record, augment && settings.colour_augment, synthetic, rng);
    Some(TsInstance {
        dropout_seed: if augment { rng.random() } else { 0 },
        points,
        colours,
        class: usize::from(record.class_id.saturating_sub(1)),
        translation: translation.map(|v| v as f32).into(),
        size: size.map(|v| v as f32).into(),
    })
}

/// Makes the batches of records.
#[derive(Debug, Clone)]
pub struct TsBatcher {
    /// The network.
    pub model: TsNetConfig,
    /// `[vinet]`.
    pub settings: VINetSection,
    /// Whether to augment (training) or only centre (validation).
    pub augment: bool,
    /// Which records are synthetic.
    pub synthetic: SyntheticRecords,
}

impl TsBatcher {
    /// The batch of `records` on `device`; a record without targets is an error naming it.
    pub fn batch(
        &self,
        records: &[Record],
        indices: Vec<usize>,
        rng: &mut BatchRng,
        device: &Device,
    ) -> std::result::Result<TsBatch, DataError> {
        let mut instances = Vec::with_capacity(records.len());
        for (record, &index) in records.iter().zip(&indices) {
            let synthetic = self.synthetic.contains(index);
            let instance = ts_instance(record, &self.settings, self.augment, synthetic, rng)
                .ok_or_else(|| {
                    DataError::format(
                        Path::new("."),
                        format!(
                            "cache record {index} (image {} instance {}): no targets for VI-Net's translation and size",
                            record.image, record.instance_id
                        ),
                    )
                })?;
            instances.push(instance);
        }
        TsBatch::new(&self.model, instances, indices, self.augment, device)
            .map_err(|e| DataError::format(Path::new("."), e))
    }
}

/// The translation-and-size network trained from `[vinet.ts]` and `[optim]`.
pub struct TsStage<'a> {
    config: &'a Config,
    model_config: TsNetConfig,
    device: Device,
    val_set: Option<CacheDataset>,
    synthetic: SyntheticRecords,
}

impl<'a> TsStage<'a> {
    /// The stage of `config` on `device`, validating on `val_set`; `synthetic` says which
    /// training records are CAMERA-style.
    pub fn new(
        config: &'a Config,
        device: &Device,
        val_set: Option<CacheDataset>,
        synthetic: SyntheticRecords,
    ) -> Result<Self> {
        Ok(Self {
            config,
            model_config: config.vinet.ts.network.clone(),
            device: device.clone(),
            val_set,
            synthetic,
        })
    }

    /// The steps it trains.
    pub fn steps(config: &Config) -> usize {
        match config.vinet.ts.steps {
            0 => config.optim.max_steps,
            n => n,
        }
    }

    fn batcher_with(&self, augment: bool) -> TsBatcher {
        TsBatcher {
            model: self.model_config.clone(),
            settings: self.config.vinet.clone(),
            augment,
            synthetic: self.synthetic.clone(),
        }
    }

    fn losses(model: &TsNet, batch: &TsBatch) -> StepLoss {
        let out = model.forward(&batch.input);
        let l = ts_loss(&out, batch.translation.clone(), batch.size.clone());
        StepLoss {
            total: l.total,
            terms: TERMS
                .iter()
                .map(|n| n.to_string())
                .zip([l.translation, l.size])
                .collect(),
        }
    }
}

impl Stage for TsStage<'_> {
    type Module = TsNet;
    type Batch = TsBatch;

    fn facts(&self) -> StageFacts {
        let steps = Self::steps(self.config);
        let optim = crate::config::OptimSection {
            max_steps: steps,
            ..self.config.optim.clone()
        };
        StageFacts {
            label: "translation-and-size stage".into(),
            folder: FOLDER.into(),
            ..StageFacts::first_stage("VI-Net translation and size", &TERMS, steps, &optim)
        }
    }

    fn device(&self) -> &Device {
        &self.device
    }

    /// Batches on the autodiff device, so that batch norm trains on batch statistics.
    fn batcher(&self) -> MakeBatch<TsBatch> {
        let batcher = self.batcher_with(true);
        let device = self.device.clone().autodiff();
        Box::new(move |records, indices, rng| batcher.batch(&records, indices, rng, &device))
    }

    fn fresh(&self) -> Result<Fresh<TsNet>> {
        let seed = self.config.optim.seed;
        let module = self
            .model_config
            .init_seeded(seed, &self.device.clone().autodiff())
            .context("building VI-Net's translation-and-size network")?;
        Ok(Fresh::at_start(module, seed))
    }

    fn module_for(&self, dir: &Path, state: serde_json::Value) -> Result<TsNet> {
        TsState::check(dir, state, KIND, &self.model_config, "[vinet.ts]")?;
        let device = self.device.clone().autodiff();
        dualpose_model::init_for_loading(|| self.model_config.init(&device))
            .context("building VI-Net's translation-and-size network")
    }

    fn loss(&self, model: &TsNet, batch: &TsBatch) -> Result<StepLoss> {
        Ok(Self::losses(model, batch))
    }

    /// The mean loss over `[data.val]` in evaluation mode, on points only centred.
    fn validate(&self, model: &TsNet) -> Result<Option<f64>> {
        let Some(val) = &self.val_set else {
            return Ok(None);
        };
        let batcher = self.batcher_with(false);
        let model = model.valid();
        let mut rng = BatchRng::seed_from_u64(0);
        let loss = val.mean_loss(self.config.data.batch_size, |records, indices| {
            let batch = batcher.batch(&records, indices, &mut rng, &self.device)?;
            Ok(scalar(Self::losses(&model, &batch).total))
        })?;
        Ok(Some(loss))
    }

    fn state_json(&self, header: CheckpointHeader) -> Result<String> {
        TsState::json(header, KIND, &self.model_config)
    }

    fn describe(&self) -> String {
        format!(
            "PointNet++ on {} points, centres {:?}, propagation widths {:?}",
            self.config.vinet.points, self.model_config.centres, self.model_config.propagation
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> TsNetConfig {
        TsNetConfig::new()
            .with_centres(vec![8, 4, 2, 1])
            .with_abstraction(vec![vec![4], vec![4], vec![4], vec![4]])
            .with_propagation(vec![vec![4], vec![4], vec![4], vec![4]])
            .with_head_hidden([4, 6])
    }

    fn instance(k: usize) -> TsInstance {
        let points = (0..16)
            .map(|i| {
                let t = (i * 7 + k) as f32;
                [0.01 * t.sin(), 0.02 * t.cos(), 0.003 * t]
            })
            .collect();
        TsInstance {
            points,
            colours: vec![[0.5; 3]; 16],
            class: k % 6,
            translation: [0.0; 3],
            size: [0.1; 3],
            dropout_seed: 100 + k as u64,
        }
    }

    fn values(t: &Tensor<2>) -> Vec<f32> {
        t.clone().into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn dropout_masks_follow_each_instance_through_a_split() {
        let device = Device::flex();
        let config = tiny();
        let instances: Vec<_> = (0..4).map(instance).collect();
        let whole = TsBatch::new(&config, instances, vec![0, 1, 2, 3], true, &device).unwrap();
        let masks = whole.input.dropout.as_ref().expect("masks");
        let kept = values(&masks[0]);
        let scale = 1.0 / (1.0 - config.dropout) as f32;
        assert!(kept.iter().all(|&v| v == 0.0 || (v - scale).abs() < 1e-6));
        let dropped = kept.iter().filter(|&&v| v == 0.0).count() as f64 / kept.len() as f64;
        assert!(dropped > 0.05 && dropped < 0.5, "{dropped}");
        assert_ne!(values(&masks[0]), values(&masks[1]), "one stream per head");
        let shares = whole.split(2).unwrap();
        for (head, mask) in masks.iter().enumerate() {
            let joined: Vec<f32> = shares
                .iter()
                .flat_map(|s| values(&s.input.dropout.as_ref().unwrap()[head]))
                .collect();
            assert_eq!(joined, values(mask));
        }
        // Without augmentation there is no dropout.
        let plain = TsBatch::new(&config, vec![instance(0)], vec![0], false, &device).unwrap();
        assert!(plain.input.dropout.is_none());
    }
}
