//! The Burn side of the data loader: flat batch arrays to the network's input and target
//! tensors.

use burn::tensor::{Device, Tensor, TensorData};
use dualpose_data::loader::BatchArrays;
use dualpose_model::PoseInput;
use dualpose_model::loss::PoseTargets;

/// Moves a batch onto `device`: maps `[B, n, n, C]` (turned grid-major by the model's input
/// helper), points `[B, N, 3]`, and the targets.
pub fn to_tensors(batch: BatchArrays, device: &Device) -> (PoseInput, PoseTargets) {
    let (b, n, p) = (batch.batch, batch.grid, batch.n_points);
    let dis = Tensor::<4>::from_data(TensorData::new(batch.dis, [b, n, n, 1]), device);
    let rgb = Tensor::<4>::from_data(TensorData::new(batch.rgb, [b, n, n, 3]), device);
    let points = Tensor::<3>::from_data(TensorData::new(batch.points, [b, p, 3]), device);
    let targets = PoseTargets {
        quaternion: Tensor::from_data(TensorData::new(batch.quaternion, [b, 4]), device),
        translation: Tensor::from_data(TensorData::new(batch.translation, [b, 3]), device),
        size: Tensor::from_data(TensorData::new(batch.size, [b, 3]), device),
    };
    (PoseInput::from_batch_major(dis, rgb, points), targets)
}
