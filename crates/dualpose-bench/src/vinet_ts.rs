//! The translation-and-size part of `dualpose bench vinet`: VI-Net's PointNet++ network of the
//! same preset on generated box-surface point clouds, its neighbourhoods (computed on the host)
//! timed apart from the network.

use burn::prelude::*;
use dualpose_model::vinet::pointnet::{TsInput, TsNet, TsNetConfig, ts_loss};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::{Result, TrainError, median_seconds, sync};

/// The translation-and-size network's figures.
#[derive(Debug, Clone, Serialize)]
pub struct TsRecord {
    /// Trainable parameters.
    pub params: usize,
    /// Points per instance.
    pub points: usize,
    /// The training batch's neighbourhoods on the host (farthest points, balls, three nearest),
    /// which the loader computes beside the step.
    pub neighbourhoods_s: f64,
    /// Whole training steps (forward, loss, backward, the host Adam), neighbourhoods given.
    pub train_step_s: f64,
    /// The batch over the step (the loader computes the neighbourhoods beside it, on its own
    /// thread).
    pub train_samples_per_s: f64,
    /// Forward and loss alone.
    pub train_forward_s: f64,
    /// The batch-1 inference forward, its neighbourhoods included.
    pub infer_ms_per_instance: f64,
}

/// A box's visible faces, about 15 cm across, centred by their mean, with colours.
fn instance(points: usize, rng: &mut ChaCha8Rng) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let extents: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.05..0.2));
    let mut cloud: Vec<[f32; 3]> = (0..points)
        .map(|_| {
            let face = rng.random_range(0..3);
            std::array::from_fn(|a| match a == face {
                true => -0.5 * extents[a],
                false => rng.random_range(-0.5..0.5) * extents[a],
            })
        })
        .collect();
    let mean: [f32; 3] =
        std::array::from_fn(|a| cloud.iter().map(|p| p[a]).sum::<f32>() / points as f32);
    for p in &mut cloud {
        for a in 0..3 {
            p[a] -= mean[a];
        }
    }
    let colours = (0..points)
        .map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)))
        .collect();
    (cloud, colours)
}

fn batch_input(
    config: &TsNetConfig,
    batch: usize,
    points: usize,
    device: &Device,
) -> Result<TsInput> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (clouds, colours): (Vec<_>, Vec<_>) =
        (0..batch).map(|_| instance(points, &mut rng)).unzip();
    let classes: Vec<usize> = (0..batch).map(|i| i % config.classes).collect();
    Ok(TsInput::new(config, &clouds, &colours, &classes, device)?)
}

/// Measures the translation-and-size network of preset `name` at `batch` with `points`
/// points per instance on `base`.
pub fn measure(
    name: &str,
    base: &Device,
    batch: usize,
    points: usize,
    iters: usize,
) -> Result<TsRecord> {
    let config = TsNetConfig::preset(name).ok_or_else(|| {
        TrainError::invalid(format!("unknown translation-and-size preset `{name}`"))
    })?;
    let device = base.clone().autodiff();
    let model: TsNet = config.init_seeded(0, &device)?;
    let params = crate::vinet_training::trainable_params(&model);
    let neighbourhoods_s = median_seconds(iters, || {
        std::hint::black_box(batch_input(&config, batch, points, &device)?);
        Ok(())
    })?;
    let input = batch_input(&config, batch, points, &device)?;
    let target = Tensor::<2>::zeros([batch, 3], &device);
    let loss = |model: &TsNet| {
        let out = model.forward(&input);
        ts_loss(&out, target.clone(), target.clone() + 0.1).total
    };
    let train_forward_s = median_seconds(iters, || sync(loss(&model)).map(|_| ()))?;
    let (train_step_s, model) =
        crate::vinet_training::timed_training_steps(model, loss, base, iters)?;
    let model = model.valid();
    let infer_s = median_seconds(iters, || {
        let single = batch_input(&config, 1, points, base)?;
        sync(model.forward(&single).translation).map(|_| ())
    })?;
    Ok(TsRecord {
        params,
        points,
        neighbourhoods_s,
        train_step_s,
        train_samples_per_s: batch as f64 / train_step_s,
        train_forward_s,
        infer_ms_per_instance: infer_s * 1e3,
    })
}

impl TsRecord {
    /// The printed summary.
    pub fn summary(&self) -> String {
        format!(
            "translation and size: {} parameters, {} points; training {:.2} samples/s ({:.3} s per step, forward {:.3} s, neighbourhoods on the host {:.3} s per batch); inference, batch 1: {:.1} ms per instance",
            self.params,
            self.points,
            self.train_samples_per_s,
            self.train_step_s,
            self.train_forward_s,
            self.neighbourhoods_s,
            self.infer_ms_per_instance
        )
    }
}
