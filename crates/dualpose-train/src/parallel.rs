//! The gradients of a step, on one device or data-parallel over several, for any [`Stage`]:
//! the one place training differentiates a loss.
//!
//! Over several devices each replica is the module forked onto its device ([`Module::fork`]),
//! takes an equal share of the global batch, and differentiates its share of the loss; the
//! gradients are moved to the main device ([`GradientsParams::to_device`]) and summed there
//! ([`GradientsAccumulator`]). Each share's loss is scaled by its share of the batch, so the sum
//! is the gradient of the global batch's mean loss, and one optimiser step on the main module
//! keeps the replicas identical (they are forked afresh every step). The replicas run on
//! threads of their own.
//!
//! A device may appear more than once (two replicas on one device), which is how the
//! algorithm is tested on a machine with one CPU and no GPU. Burn's all-reduce
//! (`burn::tensor::distributed`) exists only on CUDA (NCCL), which this build does not include, so
//! every backend here takes this gradient-transfer path.

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::Device;

use crate::error::{Result, TrainError};
use crate::stage::{Logged, Stage, StageBatch, StageFacts, StepLoss};

/// The logged values of a step: the total and the stage's terms.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepValues {
    /// The total loss.
    pub value: f64,
    /// The named terms, in the stage's order.
    pub terms: Vec<f64>,
}

impl StepValues {
    /// Whether the total and every term are finite.
    pub fn is_finite(&self) -> bool {
        self.value.is_finite() && self.terms.iter().all(|v| v.is_finite())
    }
}

/// The loss values of `batch` and the gradients of its total with respect to `module`: on the
/// module's device when `replicas` is empty, else one replica per entry of `replicas`
/// (autodiff devices) on equal shares, summed on `main` (the module's plain device).
pub fn gradients<S: Stage>(
    stage: &S,
    facts: &StageFacts,
    module: &S::Module,
    batch: &S::Batch,
    replicas: &[Device],
    main: &Device,
) -> Result<(StepValues, GradientsParams)> {
    if replicas.is_empty() {
        return differentiate(stage, facts, module, batch, None);
    }
    let shares = batch.split(replicas.len()).map_err(TrainError::invalid)?;
    let weight = 1.0 / replicas.len() as f64;
    let results = std::thread::scope(|scope| {
        let handles: Vec<_> = shares
            .into_iter()
            .zip(replicas)
            .map(|(share, device)| {
                let replica = module.clone().fork(device);
                let share = share.moved_to(device);
                scope.spawn(move || {
                    let (values, grads) =
                        differentiate(stage, facts, &replica, &share, Some(weight))?;
                    Ok::<_, TrainError>((values, grads.to_device(main, &replica)))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join())
            .collect::<std::result::Result<Vec<_>, _>>()
    })
    .map_err(|_| TrainError::invalid("a training replica panicked".to_string()))?;
    // Summed in replica order, so the result does not depend on which thread finished first.
    let mut accumulator = GradientsAccumulator::<S::Module>::new();
    let mut total = StepValues::default();
    for result in results {
        let (values, grads) = result?;
        total.value += values.value;
        total.terms.resize(values.terms.len(), 0.0);
        for (sum, v) in total.terms.iter_mut().zip(&values.terms) {
            *sum += v;
        }
        accumulator.accumulate(module, grads);
    }
    Ok((total, accumulator.grads()))
}

/// Forward and backward of `module` on `batch`, the loss scaled by `weight` when given.
fn differentiate<S: Stage>(
    stage: &S,
    facts: &StageFacts,
    module: &S::Module,
    batch: &S::Batch,
    weight: Option<f64>,
) -> Result<(StepValues, GradientsParams)> {
    let loss = stage.loss(module, batch)?;
    let values = logged_values(facts, &loss)?;
    let (total, scale) = match weight {
        Some(w) => (loss.total * w, w),
        None => (loss.total, 1.0),
    };
    let values = StepValues {
        value: values.value * scale,
        terms: values.terms.iter().map(|v| v * scale).collect(),
    };
    let grads = GradientsParams::from_grads(total.backward(), module);
    Ok((values, grads))
}

/// The values the log writes of a step's loss tensors; the terms must be the stage's, in its
/// order.
fn logged_values(facts: &StageFacts, loss: &StepLoss) -> Result<StepValues> {
    let names: Vec<&str> = loss.terms.iter().map(|(name, _)| name.as_str()).collect();
    if names != facts.terms.iter().map(String::as_str).collect::<Vec<_>>() {
        return Err(TrainError::invalid(format!(
            "the {} loss has the terms {names:?}, its facts name {:?}",
            facts.label, facts.terms
        )));
    }
    let scalar = |t: &burn::tensor::Tensor<1>| f64::from(t.clone().into_scalar::<f32>());
    let terms: Vec<f64> = loss.terms.iter().map(|(_, t)| scalar(t)).collect();
    let value = match facts.logged {
        Logged::Total => scalar(&loss.total),
        Logged::MeanOfTerms => terms.iter().sum::<f64>() / terms.len().max(1) as f64,
    };
    Ok(StepValues { value, terms })
}
