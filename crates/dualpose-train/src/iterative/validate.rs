//! Validation of DualPoseNet (Iterative) on `[data.val]`, as DenseFusion validates: the ADD
//! (ADD-S for symmetric objects) over model points, of the first stage's estimate (which starts
//! the second stage once below `iterative.start_margin`) and of the second stage's last
//! iteration (which picks the second stage's best checkpoint).

use std::sync::Arc;

use burn::data::dataset::Dataset;
use burn::tensor::{Device, Tensor};
use dualpose_model::DualPoseNet;
use dualpose_model::iterative::{ResidualRefiner, residual_distances, to_object_frame};

use super::{ModelPoints, first_stage, stage_loss, symmetric_of};
use crate::batch::{CacheDataset, PoseBatcher, TrainingBatch};
use crate::config::Config;
use crate::error::Result;

/// What validation reads: the records, their models, the dataset family (for the symmetric
/// objects) and the batch size.
pub(crate) struct ValidationSet {
    /// The validation records.
    pub records: CacheDataset,
    /// The models of the training and validation caches.
    pub models: Arc<ModelPoints>,
    /// The dataset family of the sources.
    pub family: dualpose_geometry::datasets::Dataset,
    /// Records per batch.
    pub batch_size: usize,
}

impl ValidationSet {
    /// The validation set of `config` on `records` with the caches' `models`
    /// ([`ModelPoints::of_config`]); `None` where they hold no models (NOCS sources).
    pub(crate) fn of(
        config: &Config,
        records: CacheDataset,
        models: Arc<ModelPoints>,
    ) -> Result<Option<Self>> {
        if models.is_empty() {
            return Ok(None);
        }
        Ok(Some(Self {
            records,
            models,
            family: config.training_dataset()?,
            batch_size: config.data.batch_size,
        }))
    }

    /// Runs `each` on every validation batch (on `device`, with the batch's model points) and
    /// returns the instance-weighted mean of what it gives; NaN for an empty set.
    fn mean(
        &self,
        device: &Device,
        mut each: impl FnMut(&TrainingBatch, Tensor<3>, &[bool]) -> Result<f64>,
    ) -> Result<f64> {
        let indices: Vec<usize> = (0..self.records.len()).collect();
        let (mut sum, mut count) = (0.0, 0usize);
        for chunk in indices.chunks(self.batch_size.max(1)) {
            let records = self.records.get_many(chunk.to_vec())?;
            let batch = PoseBatcher.stack(records, chunk.to_vec(), device)?;
            let models = self.models.of(&batch.classes, device)?;
            let symmetric = symmetric_of(&batch.classes, self.family);
            sum += each(&batch, models, &symmetric)? * chunk.len() as f64;
            count += chunk.len();
        }
        Ok(if count == 0 {
            f64::NAN
        } else {
            sum / count as f64
        })
    }

    /// The mean ADD(-S) in metres of the first stage's explicit pose (`first` a plain network
    /// on `device`).
    pub(crate) fn first_stage_add(&self, first: &DualPoseNet, device: &Device) -> Result<f64> {
        self.mean(device, |batch, models, symmetric| {
            let out = first_stage(first, batch, 1, Some(models));
            let Some(points) = out.loss_points else {
                return Ok(f64::NAN);
            };
            let estimated =
                to_object_frame(points, out.rotation, out.translation, out.diagonal.clone());
            let b = symmetric.len();
            let identity = Tensor::<2>::eye(3, device)
                .reshape([1, 3, 3])
                .repeat_dim(0, b);
            let distances = residual_distances(
                identity,
                Tensor::zeros([b, 3], device),
                out.canonical,
                estimated,
                symmetric,
            );
            // In units of the estimated diagonal: back to metres.
            let metres = distances * out.diagonal.reshape([b]);
            Ok(f64::from(metres.mean().into_scalar::<f32>()))
        })
    }

    /// The mean ADD(-S) over model points, in units of the estimated diagonal, after the last
    /// of `iterations` of the second stage (`refiner` and `first` plain, on `device`).
    pub(crate) fn second_stage_add(
        &self,
        first: &DualPoseNet,
        refiner: &ResidualRefiner,
        input_points: usize,
        iterations: usize,
        device: &Device,
    ) -> Result<f64> {
        self.mean(device, |batch, models, symmetric| {
            let out = first_stage(first, batch, input_points, Some(models));
            let (_, values) = stage_loss(refiner, out, symmetric, iterations, None, device);
            Ok(values
                .last()
                .map_or(f64::NAN, |v| f64::from(v.clone().into_scalar::<f32>())))
        })
    }
}
