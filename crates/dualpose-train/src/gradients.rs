//! How much each loss term pulls on the network at a checkpoint (`dualpose gradients`): the
//! gradient norm of every term of the training loss, over the shared encoder and over the whole
//! network, and how the explicit residuals sit against Huber's threshold.
//!
//! A loss whose gradient fades as its residuals shrink (Huber below its delta, where it is half
//! the squared error) hands the direction of Adam's step to the terms that still pull; the
//! unsquared L2 norm keeps a gradient of unit size per row. This measures which one a checkpoint
//! is in, on a fixed sample of its training records.

use std::path::Path;
use std::sync::Arc;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use dualpose_data::loader::{EpochSampler, SamplerState, TrainingSet};
use dualpose_model::DualPoseNet;
use dualpose_model::PoseOutput;
use dualpose_model::loss::{Loss, LossKind, term_losses, training_loss};
use serde::Serialize;

use crate::batch::{CacheDataset, PoseBatcher, TrainingBatch};
use crate::checkpoint;
use crate::config::Config;
use crate::error::{Result, fail};
use crate::progress::Progress;

/// One term of the training loss at a checkpoint, averaged over the sampled batches.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TermGradient {
    /// `quaternion`, `translation`, `size`, `implicit` (already times `optim.lambda_implicit`)
    /// or `total`.
    pub term: String,
    /// The term's value (as it enters the total).
    pub loss: f64,
    /// The L2 norm of its gradient over the encoder's parameters (the part every term shares).
    pub encoder_norm: f64,
    /// The L2 norm of its gradient over every parameter.
    pub network_norm: f64,
}

/// Where the residuals of one explicit output lie (over every element of the sample).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Residuals {
    /// `quaternion`, `translation` or `size`.
    pub output: String,
    /// The root mean square of prediction minus target, over elements.
    pub rms: f64,
    /// The median over instances of the norm of an instance's residual row (the typical
    /// instance, where the root mean square weighs the worst).
    pub median_norm: f64,
    /// The share of elements with `|residual| <= optim.huber_delta` (Huber's quadratic part;
    /// NaN under L2).
    pub within_delta: f64,
    /// The share of the term's pull on the outputs that comes from the tenth of the instances
    /// that pull hardest. An instance's pull is the norm of the term's gradient with respect to
    /// its output row, up to the batch mean's constant: `clamp(e, -delta, delta)` under Huber
    /// (the residual itself inside delta), a unit vector under L2, where every instance pulls
    /// alike and the share is a tenth.
    pub top_tenth_share: f64,
}

/// The gradients of a checkpoint's loss terms.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GradientReport {
    /// The checkpoint folder.
    pub checkpoint: String,
    /// Its training step.
    pub step: usize,
    /// The loss measured (the configuration's, `huber (delta 1)` or `l2`).
    pub loss: String,
    /// Batches sampled.
    pub batches: usize,
    /// Instances per batch.
    pub batch_size: usize,
    /// Per term, then the total.
    pub terms: Vec<TermGradient>,
    /// Per explicit output.
    pub residuals: Vec<Residuals>,
}

impl std::fmt::Display for GradientReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} (step {}), loss {}, {} batches of {}",
            self.checkpoint, self.step, self.loss, self.batches, self.batch_size
        )?;
        writeln!(
            f,
            "{:<12} {:>12} {:>14} {:>14}",
            "term", "loss", "|grad| encoder", "|grad| all"
        )?;
        for t in &self.terms {
            writeln!(
                f,
                "{:<12} {:>12.6} {:>14.6} {:>14.6}",
                t.term, t.loss, t.encoder_norm, t.network_norm
            )?;
        }
        writeln!(
            f,
            "{:<12} {:>12} {:>14} {:>14} {:>16}",
            "output", "rms residual", "median |row|", "within delta", "top tenth's pull"
        )?;
        for r in &self.residuals {
            writeln!(
                f,
                "{:<12} {:>12.6} {:>14.6} {:>13.1}% {:>15.1}%",
                r.output,
                r.rms,
                r.median_norm,
                100.0 * r.within_delta,
                100.0 * r.top_tenth_share
            )?;
        }
        Ok(())
    }
}

/// The terms, in report order.
const TERMS: [&str; 5] = ["quaternion", "translation", "size", "implicit", "total"];

/// Measures the gradient of each term of `config`'s training loss at `checkpoint` (a
/// checkpoint or run folder) on `batches` batches of the training caches, drawn in the seeded
/// order of `optim.seed` from the start of an epoch, on `device` (an autodiff one is made of it).
pub fn term_gradients(
    config: &Config,
    checkpoint_path: &Path,
    batches: usize,
    device: &Device,
    progress: &dyn Progress,
) -> Result<GradientReport> {
    if batches == 0 {
        fail!(Config["--batches"]; "--batches must be at least 1");
    }
    let dir = checkpoint::resolve(checkpoint_path)?;
    let training = device.clone().autodiff();
    let (model, state) = checkpoint::load_model(&dir, &training)?;
    let caches = crate::prepare::prepare_all(config, &config.data.cache_dir, progress)?;
    let set = Arc::new(TrainingSet::open(&caches.train)?);
    let batch_size = config.data.batch_size;
    let seed = SamplerState {
        seed: config.optim.seed,
        epoch: 0,
        position: 0,
    };
    let mut sampler = EpochSampler::new(set.len(), batch_size, seed)
        .map_err(crate::error::TrainError::invalid)?;
    let dataset = CacheDataset::new(set);
    let loss = config.optim.training_loss();
    let lambda = config.optim.lambda_implicit;
    let mut sums = Sums::default();
    let task = progress.task("gradients", "batches");
    for k in 0..batches {
        let indices = sampler.next_batch();
        let records = indices
            .iter()
            .map(|&i| burn::data::dataset::Dataset::get(&dataset, i))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let batch = PoseBatcher.stack(records, indices, &training)?;
        sums.add_batch(&model, &batch, loss, lambda);
        task.update(k + 1, batches, "");
    }
    Ok(sums.report(&dir, state.step, loss, batches, batch_size))
}

/// Running sums over the batches.
#[derive(Default)]
struct Sums {
    /// Per term: loss, encoder norm, network norm (each summed over batches).
    terms: [[f64; 3]; 5],
    /// Per term: whether the network has it (the implicit one needs Ψ_im).
    present: [bool; 5],
    /// Per explicit output: sum of squared residuals, elements within delta, elements.
    residuals: [[f64; 3]; 3],
    /// Per explicit output: each instance's pull (see [`Residuals::top_tenth_share`]).
    pulls: [Vec<f64>; 3],
    /// Per explicit output: each instance's residual norm.
    norms: [Vec<f64>; 3],
}

impl Sums {
    fn add_batch(&mut self, model: &DualPoseNet, batch: &TrainingBatch, loss: Loss, lambda: f64) {
        for (k, term) in TERMS.iter().enumerate() {
            // Burn's backward consumes the graph: one forward per term.
            let output = model.forward(batch.input.clone());
            if k == 0 {
                self.add_residuals(&output, batch, loss);
            }
            let Some(value) = term_value(&output, batch, loss, lambda, term) else {
                continue;
            };
            self.present[k] = true;
            let scalar = f64::from(value.clone().into_scalar::<f32>());
            let mut grads = value.backward();
            let encoder = GradientsParams::from_module(&mut grads, &model.encoder);
            let encoder_norm = squared_norm(&model.encoder, &encoder);
            let rest = GradientsParams::from_grads(grads, model);
            let network_norm = encoder_norm + squared_norm(model, &rest);
            self.terms[k][0] += scalar;
            self.terms[k][1] += encoder_norm.sqrt();
            self.terms[k][2] += network_norm.sqrt();
        }
    }

    /// Adds the residuals of the explicit outputs of `batch`.
    fn add_residuals(&mut self, output: &PoseOutput, batch: &TrainingBatch, loss: Loss) {
        let targets = &batch.targets;
        let pairs = [
            (output.quaternion.clone(), targets.quaternion.clone()),
            (output.translation.clone(), targets.translation.clone()),
            (output.size.clone(), targets.size.clone()),
        ];
        for (k, (prediction, target)) in pairs.into_iter().enumerate() {
            let residual: Vec<f32> = (prediction - target)
                .into_data()
                .try_to_vec()
                .unwrap_or_default();
            let delta = loss.huber_delta;
            self.residuals[k][0] += residual.iter().map(|r| f64::from(r * r)).sum::<f64>();
            self.residuals[k][1] += residual
                .iter()
                .filter(|r| f64::from(r.abs()) <= delta)
                .count() as f64;
            self.residuals[k][2] += residual.len() as f64;
            let width = (residual.len() / batch.indices.len().max(1)).max(1);
            self.pulls[k].extend(residual.chunks(width).map(|row| pull(row, loss)));
            self.norms[k].extend(
                residual
                    .chunks(width)
                    .map(|row| norm(row.iter().map(|&e| f64::from(e)))),
            );
        }
    }

    fn report(
        &self,
        dir: &Path,
        step: usize,
        loss: Loss,
        batches: usize,
        batch_size: usize,
    ) -> GradientReport {
        let n = batches as f64;
        let terms = TERMS
            .iter()
            .zip(&self.terms)
            .zip(self.present)
            .filter(|(_, present)| *present)
            .map(|((term, sums), _)| TermGradient {
                term: term.to_string(),
                loss: sums[0] / n,
                encoder_norm: sums[1] / n,
                network_norm: sums[2] / n,
            })
            .collect();
        let residuals = ["quaternion", "translation", "size"]
            .iter()
            .zip(&self.residuals)
            .zip(self.pulls.iter().zip(&self.norms))
            .map(|((output, sums), (pulls, norms))| Residuals {
                output: output.to_string(),
                rms: (sums[0] / sums[2].max(1.0)).sqrt(),
                median_norm: median(norms),
                within_delta: if loss.kind == LossKind::Huber {
                    sums[1] / sums[2].max(1.0)
                } else {
                    f64::NAN
                },
                top_tenth_share: top_tenth_share(pulls),
            })
            .collect();
        GradientReport {
            checkpoint: dir.display().to_string(),
            step,
            loss: loss.to_string(),
            batches,
            batch_size,
            terms,
            residuals,
        }
    }
}

/// One term of the loss of `batch` from the network's `output` (`None`: the implicit term of a
/// network without Ψ_im).
fn term_value(
    output: &PoseOutput,
    batch: &TrainingBatch,
    loss: Loss,
    lambda: f64,
    term: &str,
) -> Option<Tensor<1>> {
    let points = batch.input.points.clone();
    if term == "total" {
        return Some(training_loss(output, &batch.targets, points, loss, lambda).total);
    }
    let terms = term_losses(output, &batch.targets, points, loss);
    match term {
        "quaternion" => Some(terms.quaternion),
        "translation" => Some(terms.translation),
        "size" => Some(terms.size),
        _ => terms.implicit.map(|t| t * lambda),
    }
}

/// How hard one instance's output row with residuals `row` pulls under `loss`: the norm of the
/// term's gradient with respect to the row, without the batch mean's constant.
fn pull(row: &[f32], loss: Loss) -> f64 {
    match loss.kind {
        LossKind::L2 => 1.0,
        LossKind::Huber => norm(
            row.iter()
                .map(|&e| f64::from(e).clamp(-loss.huber_delta, loss.huber_delta)),
        ),
    }
}

/// The Euclidean norm of `values`.
fn norm(values: impl Iterator<Item = f64>) -> f64 {
    values.map(|v| v * v).sum::<f64>().sqrt()
}

/// The median of `values` (the mean of the middle two for an even count; NaN when empty).
fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    match sorted.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => sorted[n / 2],
        n => (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0,
    }
}

/// The share of the sum of `pulls` held by its largest tenth (at least one value).
fn top_tenth_share(pulls: &[f64]) -> f64 {
    let mut sorted = pulls.to_vec();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let total: f64 = sorted.iter().sum();
    let top = sorted.len().div_ceil(10);
    if total > 0.0 {
        sorted[..top].iter().sum::<f64>() / total
    } else {
        f64::NAN
    }
}

/// The sum of squares of the gradients in `grads` of `module`'s parameters.
fn squared_norm<M: Module>(module: &M, grads: &GradientsParams) -> f64 {
    struct Norm<'a> {
        grads: &'a GradientsParams,
        sum: f64,
    }
    impl ModuleVisitor for Norm<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(grad) = self.grads.get::<D>(param.id) {
                let squares = grad.powi_scalar(2).sum().into_scalar::<f32>();
                self.sum += f64::from(squares);
            }
        }
    }
    let mut norm = Norm { grads, sum: 0.0 };
    module.visit(&mut norm);
    norm.sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pulls_follow_the_loss() {
        // Inside delta Huber pulls with the residual, beyond it with delta per element.
        assert!((pull(&[0.3, 0.4], Loss::OFFICIAL) - 0.5).abs() < 1e-7);
        assert!((pull(&[0.3, -0.4], Loss::huber(0.1)) - 0.02f64.sqrt()).abs() < 1e-7);
        assert_eq!(pull(&[0.3, 0.4], Loss::l2()), 1.0);
        // One instance of ten pulling as hard as the nine others together.
        let mut pulls = vec![1.0; 9];
        pulls.push(9.0);
        assert!((top_tenth_share(&pulls) - 0.5).abs() < 1e-12);
        assert!((top_tenth_share(&[1.0; 20]) - 0.1).abs() < 1e-12);
        assert!(top_tenth_share(&[0.0, 0.0]).is_nan());
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }
}
