//! Data-parallel gradients over several devices with Burn's multi-device machinery: each replica
//! is the network forked onto its device ([`Module::fork`]), takes an equal share of the global
//! batch, and differentiates its share of the loss; the gradients are moved to the main device
//! ([`GradientsParams::to_device`]) and summed there ([`GradientsAccumulator`]). Each share's
//! loss is scaled by its share of the batch, so the sum is the gradient of the global batch's
//! mean loss, and one optimiser step on the main network keeps the replicas identical (they are
//! forked afresh every step). The replicas run on threads of their own.
//!
//! A device may appear more than once (two replicas on one device), which is how the
//! algorithm is tested on a machine with one CPU and no GPU. Burn's all-reduce
//! (`burn::tensor::distributed`) exists only on CUDA (NCCL), which this build does not include, so
//! every backend here takes this gradient-transfer path.

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::{Device, Tensor};
use dualpose_model::loss::{LossKind, PoseTargets, training_loss};
use dualpose_model::{DualPoseNet, PoseInput};

use crate::error::{Result, TrainError};

/// The loss terms of a step, as numbers.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossValues {
    /// Explicit + lambda implicit.
    pub total: f64,
    /// The explicit term.
    pub explicit: f64,
    /// The implicit term.
    pub implicit: f64,
}

/// The loss settings of a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossSettings {
    /// Huber or L2.
    pub kind: LossKind,
    /// Weight of the implicit term.
    pub lambda: f64,
}

/// One replica's share of a batch.
struct Share {
    input: PoseInput,
    targets: PoseTargets,
}

/// Splits a batch into `parts` consecutive shares of equal size.
fn split(input: &PoseInput, targets: &PoseTargets, parts: usize) -> Result<Vec<Share>> {
    let batch = input.batch();
    if parts == 0 || !batch.is_multiple_of(parts) {
        return Err(TrainError::invalid(format!(
            "a batch of {batch} does not split evenly over {parts} devices"
        )));
    }
    let size = batch / parts;
    Ok((0..parts)
        .map(|r| {
            let at = r * size;
            Share {
                input: PoseInput {
                    dis: input.dis.clone().narrow(2, at, size),
                    rgb: input.rgb.clone().narrow(2, at, size),
                    points: input.points.clone().narrow(0, at, size),
                },
                targets: PoseTargets {
                    quaternion: targets.quaternion.clone().narrow(0, at, size),
                    translation: targets.translation.clone().narrow(0, at, size),
                    size: targets.size.clone().narrow(0, at, size),
                },
            }
        })
        .collect())
}

impl Share {
    fn moved_to(self, device: &Device) -> Self {
        Self {
            input: PoseInput {
                dis: self.input.dis.to_device(device),
                rgb: self.input.rgb.to_device(device),
                points: self.input.points.to_device(device),
            },
            targets: PoseTargets {
                quaternion: self.targets.quaternion.to_device(device),
                translation: self.targets.translation.to_device(device),
                size: self.targets.size.to_device(device),
            },
        }
    }
}

fn value(t: Tensor<1>) -> f64 {
    f64::from(t.into_scalar::<f32>())
}

/// Forward and backward of one replica on its share, the loss scaled by `weight`; the
/// gradients are returned on `main` (the main network's plain device).
fn replica_gradients(
    replica: DualPoseNet,
    share: Share,
    weight: f64,
    loss: LossSettings,
    main: &Device,
) -> (LossValues, GradientsParams) {
    let out = replica.forward(share.input.clone());
    let terms = training_loss(
        &out,
        &share.targets,
        share.input.points,
        loss.kind,
        loss.lambda,
    );
    let values = LossValues {
        total: value(terms.total.clone()) * weight,
        explicit: value(terms.explicit) * weight,
        implicit: value(terms.implicit) * weight,
    };
    let grads = GradientsParams::from_grads((terms.total * weight).backward(), &replica);
    (values, grads.to_device(main, &replica))
}

/// The gradients of the mean loss of the batch (`input`, `targets`, on the main device) with
/// respect to `model`, computed by one replica per entry of `replicas` (autodiff devices) on
/// equal shares, summed on `main` (the plain device of `model`), and the loss terms of the
/// whole batch.
pub fn data_parallel_gradients(
    model: &DualPoseNet,
    input: &PoseInput,
    targets: &PoseTargets,
    replicas: &[Device],
    main: &Device,
    loss: LossSettings,
) -> Result<(LossValues, GradientsParams)> {
    let shares = split(input, targets, replicas.len())?;
    let weight = 1.0 / replicas.len() as f64;
    let results = std::thread::scope(|scope| {
        let handles: Vec<_> = shares
            .into_iter()
            .zip(replicas)
            .map(|(share, device)| {
                let replica = model.clone().fork(device);
                let share = share.moved_to(device);
                scope.spawn(move || replica_gradients(replica, share, weight, loss, main))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join())
            .collect::<std::result::Result<Vec<_>, _>>()
    })
    .map_err(|_| TrainError::invalid("a training replica panicked".to_string()))?;
    // Summed in replica order, so the result does not depend on which thread finished first.
    let mut accumulator = GradientsAccumulator::<DualPoseNet>::new();
    let mut total = LossValues::default();
    for (values, grads) in results {
        total.total += values.total;
        total.explicit += values.explicit;
        total.implicit += values.implicit;
        accumulator.accumulate(model, grads);
    }
    Ok((total, accumulator.grads()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;
    use dualpose_model::DualPoseNetConfig;

    fn batch(device: &Device, n: usize) -> (PoseInput, PoseTargets) {
        let c = DualPoseNetConfig::small();
        device.seed(5);
        let g = c.grid;
        let u = |shape: [usize; 2]| {
            Tensor::<2>::random(shape, Distribution::Uniform(-0.5, 0.5), device)
        };
        (
            PoseInput {
                dis: Tensor::random([g, g, n, 1], Distribution::Uniform(0.0, 0.2), device),
                rgb: Tensor::random([g, g, n, 3], Distribution::Uniform(-0.5, 0.5), device),
                points: Tensor::random(
                    [n, c.n_points, 3],
                    Distribution::Uniform(-0.1, 0.1),
                    device,
                ),
            },
            PoseTargets {
                quaternion: u([n, 4]),
                translation: u([n, 3]),
                size: u([n, 3]).abs(),
            },
        )
    }

    #[test]
    fn two_replicas_on_one_device_give_the_gradient_of_the_whole_batch() {
        let main = Device::flex();
        let device = main.clone().autodiff();
        let model = DualPoseNetConfig::small()
            .init_seeded(3, &device)
            .expect("model");
        let (input, targets) = batch(&device, 4);
        let loss = LossSettings {
            kind: LossKind::Huber,
            lambda: 10.0,
        };
        let (one, g1) = data_parallel_gradients(
            &model,
            &input,
            &targets,
            std::slice::from_ref(&device),
            &main,
            loss,
        )
        .expect("one device");
        let (two, g2) = data_parallel_gradients(
            &model,
            &input,
            &targets,
            &[device.clone(), device.clone()],
            &main,
            loss,
        )
        .expect("two replicas");
        assert!(
            (one.total - two.total).abs() < 1e-5 * one.total.abs(),
            "{one:?} {two:?}"
        );
        assert_eq!(g1.len(), g2.len());
        let weight = &model.explicit.translation.output.weight;
        let (a, b) = (
            g1.get::<2>(weight.id).expect("gradient").into_data(),
            g2.get::<2>(weight.id).expect("gradient").into_data(),
        );
        a.assert_approx_eq::<f32>(&b, burn::tensor::Tolerance::relative(1e-3));
        let odd = data_parallel_gradients(
            &model,
            &input,
            &targets,
            &[device.clone(), device.clone(), device],
            &main,
            loss,
        );
        assert!(odd.is_err());
    }
}
