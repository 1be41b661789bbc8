//! The Burn side of the data pipeline: the training caches as a Burn [`Dataset`] of records and a
//! [`Batcher`] that stacks records into the network's input and target tensors. The trainer runs
//! both inside the data crate's prefetching [`Loader`](dualpose_data::loader::Loader), whose
//! sampler resumes the data order exactly.

use std::sync::Arc;

use burn::data::dataloader::batcher::Batcher;
use burn::data::dataset::Dataset;
use burn::tensor::{Device, Tensor, TensorData};
use dualpose_data::DataError;
use dualpose_data::cache::Record;
use dualpose_data::loader::{BatchArrays, TrainingSet, fetch, stack};
use dualpose_model::PoseInput;
use dualpose_model::loss::PoseTargets;
use dualpose_model::symmetric_loss::SymmetryTargets;

use crate::stage::{StageBatch, share_size};

/// One or more caches, concatenated, as a Burn dataset.
#[derive(Debug, Clone)]
pub struct CacheDataset {
    set: Arc<TrainingSet>,
}

impl CacheDataset {
    /// The dataset over `set`.
    pub fn new(set: Arc<TrainingSet>) -> Self {
        Self { set }
    }
}

impl CacheDataset {
    /// The mean over every record of a loss given per batch: the records in order, in batches
    /// of `batch` (the last one shorter), `batch_loss` giving each batch's mean over its records
    /// (the records and their indices); NaN for an empty dataset. The validation loss of every
    /// stage that scores its batches alike.
    pub(crate) fn mean_loss(
        &self,
        batch: usize,
        mut batch_loss: impl FnMut(Vec<Record>, Vec<usize>) -> crate::error::Result<f64>,
    ) -> crate::error::Result<f64> {
        let indices: Vec<usize> = (0..self.len()).collect();
        let (mut sum, mut count) = (0.0, 0usize);
        for chunk in indices.chunks(batch.max(1)) {
            let records = self.get_many(chunk.to_vec())?;
            sum += batch_loss(records, chunk.to_vec())? * chunk.len() as f64;
            count += chunk.len();
        }
        Ok(if count == 0 {
            f64::NAN
        } else {
            sum / count as f64
        })
    }
}

impl Dataset<Record, DataError> for CacheDataset {
    /// Record `index`; past the end, an error naming the index.
    fn get(&self, index: usize) -> Result<Record, DataError> {
        fetch(&self.set, index)
    }

    fn len(&self) -> usize {
        self.set.len()
    }
}

/// A batch on the device, with the record indices it came from.
#[derive(Debug, Clone)]
pub struct TrainingBatch {
    /// The network input.
    pub input: PoseInput,
    /// The explicit targets (the implicit targets follow from them and the points).
    pub targets: PoseTargets,
    /// Record indices over the concatenated caches.
    pub indices: Vec<usize>,
    /// The class id (YCB class index, LineMOD object id) of each record.
    pub classes: Vec<u8>,
    /// The symmetry of each record, for the invariant loss (`optim.symmetry`); `None` for the
    /// canonical one.
    pub symmetry: Option<SymmetryTargets>,
}

impl StageBatch for TrainingBatch {
    fn len(&self) -> usize {
        self.input.batch()
    }

    fn indices(&self) -> &[usize] {
        &self.indices
    }

    /// The batch in `parts` consecutive shares of equal size (for data-parallel replicas); a
    /// batch that does not split evenly is an error.
    fn split(&self, parts: usize) -> Result<Vec<TrainingBatch>, String> {
        let size = share_size(self.len(), parts)?;
        Ok((0..parts).map(|r| self.narrow(r * size, size)).collect())
    }

    fn moved_to(self, device: &Device) -> TrainingBatch {
        TrainingBatch {
            input: self.input.to_device(device),
            targets: PoseTargets {
                quaternion: self.targets.quaternion.to_device(device),
                translation: self.targets.translation.to_device(device),
                size: self.targets.size.to_device(device),
            },
            indices: self.indices,
            classes: self.classes,
            symmetry: self.symmetry.map(|s| s.to_device(device)),
        }
    }
}

impl TrainingBatch {
    /// Instances `at..at + size`.
    fn narrow(&self, at: usize, size: usize) -> TrainingBatch {
        let (input, targets) = (&self.input, &self.targets);
        TrainingBatch {
            input: input.narrow(at, size),
            targets: PoseTargets {
                quaternion: targets.quaternion.clone().narrow(0, at, size),
                translation: targets.translation.clone().narrow(0, at, size),
                size: targets.size.clone().narrow(0, at, size),
            },
            indices: self.indices[at..at + size].to_vec(),
            classes: self.classes[at..at + size].to_vec(),
            symmetry: self.symmetry.as_ref().map(|s| s.narrow(at, size)),
        }
    }
}

/// Stacks records into a `TrainingBatch`.
#[derive(Debug, Clone, Copy, Default)]
pub struct PoseBatcher;

impl PoseBatcher {
    /// Stacks `records` (record indices `indices`) onto `device`.
    pub fn stack(
        &self,
        records: Vec<Record>,
        indices: Vec<usize>,
        device: &Device,
    ) -> Result<TrainingBatch, DataError> {
        Ok(to_batch(stack(&records, indices)?, device))
    }
}

impl Batcher<Record, Result<TrainingBatch, DataError>> for PoseBatcher {
    /// Stacks `items`; a record of another grid or point count is an error. Indices are the
    /// positions in `items`.
    fn batch(&self, items: Vec<Record>, device: &Device) -> Result<TrainingBatch, DataError> {
        let indices = (0..items.len()).collect();
        self.stack(items, indices, device)
    }
}

/// Moves a batch onto `device`: maps `[B, n, n, C]` (turned grid-major by the model's input
/// helper), points `[B, N, 3]`, and the targets.
pub(crate) fn to_batch(batch: BatchArrays, device: &Device) -> TrainingBatch {
    let (b, n, p) = (batch.batch, batch.grid, batch.n_points);
    let dis = Tensor::<4>::from_data(TensorData::new(batch.dis, [b, n, n, 1]), device);
    let rgb = Tensor::<4>::from_data(TensorData::new(batch.rgb, [b, n, n, 3]), device);
    let points = Tensor::<3>::from_data(TensorData::new(batch.points, [b, p, 3]), device);
    let targets = PoseTargets {
        quaternion: Tensor::from_data(TensorData::new(batch.quaternion, [b, 4]), device),
        translation: Tensor::from_data(TensorData::new(batch.translation, [b, 3]), device),
        size: Tensor::from_data(TensorData::new(batch.size, [b, 3]), device),
    };
    TrainingBatch {
        input: PoseInput::from_batch_major(dis, rgb, points).with_objects(&batch.classes),
        targets,
        indices: batch.indices,
        classes: batch.classes,
        symmetry: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualpose_data::instance::{Observed, Targets};

    fn record(grid: usize, n_points: usize, class_id: u8) -> Record {
        let cells = grid * grid;
        Record {
            class_id,
            instance_id: 1,
            image: 0,
            observed: Observed {
                dis: (0..cells).map(|k| k as f32).collect(),
                rgb: vec![0.5; 3 * cells],
                points: vec![[0.1, 0.2, 0.3]; n_points],
                colours: vec![[0.0; 3]; n_points],
                centroid: Default::default(),
                pixel_count: 100,
            },
            targets: Some(Targets {
                translation: [0.0, 0.0, 0.5],
                size: [0.1, 0.2, 0.3],
                quaternion: [1.0, 0.0, 0.0, 0.0],
            }),
        }
    }

    #[test]
    fn the_batcher_stacks_records_and_refuses_mixed_sizes() {
        let device = Device::flex();
        let batch = PoseBatcher
            .batch(vec![record(4, 8, 1), record(4, 8, 5)], &device)
            .expect("batch");
        assert_eq!(batch.indices, [0, 1]);
        assert_eq!(batch.input.points.dims(), [2, 8, 3]);
        let objects = batch.input.objects.clone().expect("object indices");
        let objects: Vec<i64> = objects.into_data().try_to_vec_as().expect("ints");
        assert_eq!(objects, [1, 5]);
        assert_eq!(batch.targets.size.dims(), [2, 3]);
        let size: Vec<f32> = batch.targets.size.into_data().try_into_vec().expect("f32");
        assert_eq!(size, [0.1, 0.2, 0.3, 0.1, 0.2, 0.3]);
        let mixed = PoseBatcher.batch(vec![record(4, 8, 1), record(4, 9, 1)], &device);
        assert!(mixed.unwrap_err().to_string().contains("9 points"));
        assert!(PoseBatcher.batch(Vec::new(), &device).is_err());
    }
}
