//! `dualpose bench model`: training throughput, inference latency and refinement time of
//! DualPoseNet.

use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use dualpose_model::loss::{Loss, PoseTargets, training_loss};
use dualpose_model::optim::{Adam, AdamSettings, Placement};
use dualpose_model::refine::{RefineConfig, refine_instance};
use dualpose_model::{DualPoseNet, DualPoseNetConfig, PoseInput};
use serde::Serialize;

use dualpose_train::Context;

use crate::{Result, TrainError, bail, median_seconds};

/// What `dualpose bench model` measures.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct ModelSettings {
    /// `paper`, `small`, or a JSON file holding a `DualPoseNetConfig`.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ModelSettings::default().config))]
    pub config: String,
    /// Training batch size.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ModelSettings::default().batch))]
    pub batch: usize,
    /// Timed repetitions per measurement (after one warm-up run).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ModelSettings::default().iters))]
    pub iters: usize,
    /// Refinement iteration cap (the paper's lr 1e-6 and epsilon 5e-5 are used).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ModelSettings::default().refine_iters))]
    pub refine_iters: usize,
}

impl Default for ModelSettings {
    fn default() -> Self {
        Self {
            config: "paper".into(),
            batch: 8,
            iters: 3,
            refine_iters: 50,
        }
    }
}

/// The result (the JSON record of `bench model --json`).
#[derive(Debug, Clone, Serialize)]
#[allow(missing_docs)]
pub struct ModelRecord {
    pub config: String,
    pub backend: String,
    /// The adapter's own name on a GPU backend (`NVIDIA H100 ...`), else the backend's.
    pub device_name: String,
    pub threads: usize,
    pub params: usize,
    pub batch: usize,
    pub train_samples_per_s: f64,
    pub train_step_s: f64,
    /// Training samples per second with Burn's own Adam instead of the fused one (same run).
    pub train_samples_per_s_burn_adam: f64,
    /// Seconds of a whole training step with Burn's Adam (shown in the summary, not written).
    #[serde(skip)]
    pub burn_train_step_s: f64,
    /// Forward + loss alone, on the autodiff device.
    pub train_forward_s: f64,
    /// The parts of the training forward (batch `batch`, on the autodiff device), as
    /// `forward_parts_ms`.
    pub train_forward_parts_ms: ForwardParts,
    /// Forward + loss + backward (no optimizer step).
    pub train_forward_backward_s: f64,
    /// The Adam that trains on this backend (`host` on flex / ndarray, `device` elsewhere);
    /// `train_step_s` and `train_samples_per_s` are measured with it.
    pub optimizer: String,
    /// The host (fused) Adam step alone (median, gradients computed outside the timing).
    pub fused_adam_step_s: f64,
    /// The device Adam step alone, the same way.
    pub device_adam_step_s: f64,
    /// Burn's Adam step alone, the same way.
    pub burn_adam_step_s: f64,
    /// The batch-1 forward of inference (the encoder and the explicit decoder, as the passes of
    /// the outlier-filtered inference run it).
    pub infer_ms_per_instance: f64,
    /// The whole batch-1 forward, the implicit decoder on `n_points` points included.
    pub infer_full_ms_per_instance: f64,
    /// Parts of the whole batch-1 forward, each timed alone: the spherical streams and fusion,
    /// the aggregation FCs with `fc1`/`fc2`, the explicit heads, the implicit decoder.
    pub forward_parts_ms: ForwardParts,
    /// This machine's memory read bandwidth (GB/s), and the time to read the aggregation FCs'
    /// weights once at that rate: the lower bound of a batch-1 forward.
    pub memory_read_gb_s: f64,
    pub aggregation_weights_mb: f64,
    pub aggregation_read_bound_ms: f64,
    pub refine_s_per_instance: f64,
    pub refine_iters: usize,
    /// `refine_s_per_instance / refine_iters`.
    pub refine_s_per_iter: f64,
    /// The process's peak resident memory at the end (MiB), from `/proc/self/status`.
    pub peak_rss_mib: f64,
}

/// Milliseconds of each part of a forward.
#[derive(Debug, Clone, Serialize)]
pub struct ForwardParts {
    /// The spherical streams and fusion.
    pub spherical: f64,
    /// The aggregation FCs with `fc1` / `fc2`.
    pub aggregation: f64,
    /// The explicit heads.
    pub explicit: f64,
    /// The implicit decoder.
    pub implicit: f64,
}

/// Times the parts of a forward of `model` on `input` (median of `iters` after a warm-up).
pub(crate) fn forward_parts(
    model: &DualPoseNet,
    input: &PoseInput,
    iters: usize,
) -> Result<ForwardParts> {
    let ms = |f: &mut dyn FnMut() -> Result<()>| median_seconds(iters, f).map(|s| s * 1e3);
    let taps = model
        .encoder
        .spherical_features(input.dis.clone(), input.rgb.clone());
    let feature = model.encoder.aggregate(&taps);
    let spherical = ms(&mut || {
        let taps = model
            .encoder
            .spherical_features(input.dis.clone(), input.rgb.clone());
        for t in taps {
            let _ = t.into_data();
        }
        Ok(())
    })?;
    let aggregation = ms(&mut || {
        let _ = model.encoder.aggregate(&taps).into_data();
        Ok(())
    })?;
    let explicit = ms(&mut || {
        let (q, t, s) = model.explicit.forward(feature.clone(), None);
        let _ = (q.into_data(), t.into_data(), s.into_data());
        Ok(())
    })?;
    let implicit = ms(&mut || {
        if let Some(c) = model.canonical(input.points.clone(), feature.clone(), None) {
            let _ = c.into_data();
        }
        Ok(())
    })?;
    Ok(ForwardParts {
        spherical,
        aggregation,
        explicit,
        implicit,
    })
}

pub(crate) fn load_config(name: &str) -> Result<DualPoseNetConfig> {
    if let Some(preset) = DualPoseNetConfig::preset(name) {
        return Ok(preset);
    }
    let text =
        std::fs::read_to_string(name).with_context(|| format!("reading model config {name}"))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing model config {name}"))?;
    DualPoseNetConfig::from_saved(value).with_context(|| format!("parsing model config {name}"))
}

fn wait(device: &Device) -> Result<()> {
    device
        .sync()
        .map_err(|e| TrainError::invalid(format!("waiting for the device: {e:?}")))
}

pub(crate) fn random_input(config: &DualPoseNetConfig, batch: usize, device: &Device) -> PoseInput {
    let n = config.grid;
    PoseInput {
        dis: Tensor::random(
            [n, n, batch, config.p_channels],
            Distribution::Uniform(0.0, 0.2),
            device,
        ),
        rgb: Tensor::random(
            [n, n, batch, config.x_channels],
            Distribution::Uniform(-0.5, 0.5),
            device,
        ),
        points: Tensor::random(
            [batch, config.n_points, 3],
            Distribution::Uniform(-0.1, 0.1),
            device,
        ),
        objects: None,
    }
}

/// Median seconds of a whole training step (forward, Huber loss, backward, then `step`) and of
/// the optimizer step alone, and the trained model. The step takes the model itself, not a
/// clone: a clone shares the parameter buffers, which would force a copy the trainer never makes.
fn timed_training_steps(
    iters: usize,
    device: &Device,
    model: DualPoseNet,
    input: &PoseInput,
    targets: &PoseTargets,
    mut step: impl FnMut(DualPoseNet, GradientsParams) -> Result<DualPoseNet>,
) -> Result<(f64, f64, DualPoseNet)> {
    let mut slot = Some(model);
    let mut step_times = Vec::new();
    let seconds = median_seconds(iters, || {
        let model = slot
            .take()
            .ok_or_else(|| TrainError::invalid("the model"))?;
        let out = model.forward(input.clone());
        let loss = training_loss(&out, targets, input.points.clone(), Loss::OFFICIAL, 10.0);
        let grads = GradientsParams::from_grads(loss.total.backward(), &model);
        // The graph is gone before the step.
        let _ = loss.total.into_data();
        drop(out);
        // The gradients may still be queued on a GPU backend.
        wait(device)?;
        let start = Instant::now();
        let stepped = step(model, grads)?;
        // A GPU backend queues the update: wait for it, so the time is the update's own.
        wait(device)?;
        step_times.push(start.elapsed().as_secs_f64());
        slot = Some(stepped);
        Ok(())
    })?;
    // The first call is the warm-up.
    let mut timed = step_times.split_off(1.min(step_times.len()));
    timed.sort_by(f64::total_cmp);
    let step_only = timed.get(timed.len() / 2).copied().unwrap_or(f64::NAN);
    Ok((
        seconds,
        step_only,
        slot.ok_or_else(|| TrainError::invalid("the model"))?,
    ))
}

/// The adapter's name where the backend reports one (cubecl backends), else `fallback`.
fn device_name(device: &Device, fallback: &str) -> String {
    #[cfg(feature = "wgpu")]
    if let Some(identity) = device.identity() {
        return identity.name;
    }
    let _ = device;
    fallback.to_string()
}

/// The training measurements of [`measure`].
struct TrainingTimes {
    forward_s: f64,
    forward_parts_ms: ForwardParts,
    forward_backward_s: f64,
    burn_step_s: f64,
    burn_adam_step_s: f64,
    host_step_s: f64,
    fused_adam_step_s: f64,
    device_step_s: f64,
    device_adam_step_s: f64,
}

/// Times training on random inputs and targets of `batch`: forward with the loss, backward,
/// and whole steps with Burn's Adam and with the project's on the host and on the device.
/// Returns the model after its steps.
fn measure_training(
    config: &DualPoseNetConfig,
    base: &Device,
    batch: usize,
    iters: usize,
) -> Result<(TrainingTimes, DualPoseNet)> {
    let device = base.clone().autodiff();
    let model = config.init_seeded(0, &device)?;
    let input = random_input(config, batch, &device);
    let targets = PoseTargets {
        quaternion: Tensor::random([batch, 4], Distribution::Normal(0.0, 0.5), &device),
        translation: Tensor::random([batch, 3], Distribution::Uniform(-0.02, 0.02), &device),
        size: Tensor::random([batch, 3], Distribution::Uniform(0.05, 0.2), &device),
    };
    let forward_s = median_seconds(iters, || {
        let out = model.forward(input.clone());
        let loss = training_loss(&out, &targets, input.points.clone(), Loss::OFFICIAL, 10.0);
        let _ = loss.total.into_data();
        Ok(())
    })?;
    let forward_parts_ms = forward_parts(&model, &input, iters)?;
    let forward_backward_s = median_seconds(iters, || {
        let out = model.forward(input.clone());
        let loss = training_loss(&out, &targets, input.points.clone(), Loss::OFFICIAL, 10.0);
        let grads = GradientsParams::from_grads(loss.total.backward(), &model);
        std::hint::black_box(grads);
        Ok(())
    })?;
    let mut burn_adam = AdamConfig::new().with_epsilon(1e-8).init();
    let (burn_step_s, burn_adam_step_s, model) =
        timed_training_steps(iters, base, model, &input, &targets, |m, grads| {
            Ok(burn_adam.step(1e-4, m, grads))
        })?;
    let step_with = |placement: Placement, model: DualPoseNet| {
        let mut adam = Adam::new(AdamSettings::default(), placement, &device);
        timed_training_steps(iters, base, model, &input, &targets, |m, grads| {
            Ok(adam.step(1e-4, m, grads)?)
        })
    };
    let (host_step_s, fused_adam_step_s, model) = step_with(Placement::Host, model)?;
    let (device_step_s, device_adam_step_s, model) = step_with(Placement::Device, model)?;
    let times = TrainingTimes {
        forward_s,
        forward_parts_ms,
        forward_backward_s,
        burn_step_s,
        burn_adam_step_s,
        host_step_s,
        fused_adam_step_s,
        device_step_s,
        device_adam_step_s,
    };
    Ok((times, model))
}

/// Times one instance's inference without autodiff: `(explicit decoder only, both decoders,
/// the forward's parts)`.
fn measure_inference(
    config: &DualPoseNetConfig,
    inference: &DualPoseNet,
    base: &Device,
    iters: usize,
) -> Result<(f64, f64, ForwardParts)> {
    let single = random_input(config, 1, base);
    let infer_s = median_seconds(iters, || {
        let out = inference.forward_explicit(single.clone());
        let _ = out.quaternion.into_data();
        Ok(())
    })?;
    let infer_full_s = median_seconds(iters, || {
        let out = inference.forward(single.clone());
        let _ = out.quaternion.into_data();
        Ok(())
    })?;
    Ok((
        infer_s,
        infer_full_s,
        forward_parts(inference, &single, iters)?,
    ))
}

/// Times the refinement of one random instance at `max_iters`: `(seconds, iterations run)`,
/// `(NaN, 0)` without an implicit decoder.
fn measure_refine(
    config: &DualPoseNetConfig,
    model: &DualPoseNet,
    device: &Device,
    max_iters: usize,
) -> Result<(f64, usize)> {
    if !config.implicit {
        return Ok((f64::NAN, 0));
    }
    let settings = RefineConfig {
        max_iters,
        ..RefineConfig::default()
    };
    let instance = random_input(config, 1, device);
    let start = Instant::now();
    let refined = refine_instance(model, &instance, &settings)?;
    Ok((start.elapsed().as_secs_f64(), refined.steps))
}

/// Measures the network of `settings` on `base` (a plain device, named `backend`).
pub fn measure(backend: &str, base: &Device, settings: &ModelSettings) -> Result<ModelRecord> {
    let args = settings;
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    let config = load_config(&args.config)?;
    let device = base.clone().autodiff();
    let (train, model) = measure_training(&config, base, args.batch, args.iters)?;
    let params = model.num_params();
    let optimizer = Adam::new(AdamSettings::default(), Placement::Auto, &device).kind();
    let train_step_s = if optimizer == "device" {
        train.device_step_s
    } else {
        train.host_step_s
    };
    let inference = model.valid();
    let (infer_s, infer_full_s, forward_parts_ms) =
        measure_inference(&config, &inference, base, args.iters)?;
    let aggregation_weights: usize = inference
        .encoder
        .aggregation
        .iter()
        .map(|fc| fc.weight.shape().num_elements())
        .sum();
    let memory_read_gb_s = crate::memory::read_bandwidth_gb_s();
    let aggregation_weights_mb = (aggregation_weights * 4) as f64 / 1e6;
    let (refine_s, refine_iters) = measure_refine(&config, &model, &device, args.refine_iters)?;
    Ok(ModelRecord {
        config: args.config.clone(),
        backend: backend.to_string(),
        device_name: device_name(base, backend),
        threads: crate::cores(),
        params,
        batch: args.batch,
        train_samples_per_s: args.batch as f64 / train_step_s,
        train_step_s,
        train_samples_per_s_burn_adam: args.batch as f64 / train.burn_step_s,
        burn_train_step_s: train.burn_step_s,
        train_forward_s: train.forward_s,
        train_forward_parts_ms: train.forward_parts_ms,
        train_forward_backward_s: train.forward_backward_s,
        optimizer: optimizer.to_string(),
        fused_adam_step_s: train.fused_adam_step_s,
        device_adam_step_s: train.device_adam_step_s,
        burn_adam_step_s: train.burn_adam_step_s,
        infer_ms_per_instance: infer_s * 1e3,
        infer_full_ms_per_instance: infer_full_s * 1e3,
        forward_parts_ms,
        memory_read_gb_s,
        aggregation_weights_mb,
        aggregation_read_bound_ms: aggregation_weights_mb / memory_read_gb_s,
        refine_s_per_instance: refine_s,
        refine_iters,
        refine_s_per_iter: refine_s / refine_iters.max(1) as f64,
        peak_rss_mib: crate::peak_rss_mib(),
    })
}

impl ModelRecord {
    /// The summary lines the command prints.
    pub fn summary(&self) -> String {
        let mut text = String::new();
        text += &format!("device: {}", self.device_name);
        text.push('\n');
        text += &format!(
            "{:<10} {:<8} {:>7} {:>12} {:>6} {:>16} {:>14} {:>12} {:>8}",
            "config",
            "backend",
            "threads",
            "params",
            "batch",
            "train samples/s",
            "infer ms/inst",
            "refine s",
            "iters"
        );
        text.push('\n');
        text += &format!(
            "{:<10} {:<8} {:>7} {:>12} {:>6} {:>16.2} {:>14.1} {:>12.3} {:>8}",
            self.config,
            self.backend,
            self.threads,
            self.params,
            self.batch,
            self.train_samples_per_s,
            self.infer_ms_per_instance,
            self.refine_s_per_instance,
            self.refine_iters
        );
        text.push('\n');
        text += &format!(
            "training step {:.3} s ({} Adam) = forward {:.3} s + backward {:.3} s + Adam alone: host {:.3} s, device {:.3} s (Burn's Adam: {:.3} s alone, {:.3} s per step, {:.2} samples/s)",
            self.train_step_s,
            self.optimizer,
            self.train_forward_s,
            self.train_forward_backward_s - self.train_forward_s,
            self.fused_adam_step_s,
            self.device_adam_step_s,
            self.burn_adam_step_s,
            self.burn_train_step_s,
            self.train_samples_per_s_burn_adam
        );
        text.push('\n');
        let parts = &self.train_forward_parts_ms;
        text += &format!(
            "training forward (batch {}): spherical {:.1} + aggregation {:.1} + explicit {:.1} + implicit {:.1} ms",
            self.batch, parts.spherical, parts.aggregation, parts.explicit, parts.implicit
        );
        text.push('\n');
        let parts = &self.forward_parts_ms;
        text += &format!(
            "batch-1 forward: {:.1} ms for the pose (encoder + explicit decoder), {:.1} ms whole = spherical {:.1} + aggregation {:.1} + explicit {:.1} + implicit {:.1} ms; reading the {:.0} MB of aggregation weights at {:.1} GB/s takes {:.1} ms",
            self.infer_ms_per_instance,
            self.infer_full_ms_per_instance,
            parts.spherical,
            parts.aggregation,
            parts.explicit,
            parts.implicit,
            self.aggregation_weights_mb,
            self.memory_read_gb_s,
            self.aggregation_read_bound_ms
        );
        text.push('\n');
        text += &format!(
            "refinement: {:.3} s per iteration ({} iterations)",
            self.refine_s_per_iter, self.refine_iters
        );
        text.push('\n');
        text
    }
}

#[cfg(all(test, feature = "flex"))]
mod tests {
    use super::*;

    #[test]
    fn small_model_bench_writes_every_key() {
        let settings = ModelSettings {
            config: "small".into(),
            batch: 2,
            iters: 1,
            refine_iters: 2,
        };
        let record = measure("flex", &Device::flex(), &settings).expect("bench");
        let value = serde_json::to_value(&record).expect("json");
        for key in [
            "params",
            "train_samples_per_s",
            "infer_ms_per_instance",
            "refine_s_per_instance",
            "refine_iters",
            "refine_s_per_iter",
            "backend",
            "threads",
            "optimizer",
            "device_adam_step_s",
            "infer_full_ms_per_instance",
            "forward_parts_ms",
            "memory_read_gb_s",
            "aggregation_read_bound_ms",
            "peak_rss_mib",
        ] {
            assert!(value.get(key).is_some(), "missing {key}");
        }
        let bandwidth = value["memory_read_gb_s"].as_f64().expect("a number");
        assert!(bandwidth > 0.1 && bandwidth < 10_000.0, "{bandwidth} GB/s");
        let implicit = value["forward_parts_ms"]["implicit"]
            .as_f64()
            .expect("a number");
        assert!(implicit > 0.0);
        assert!(
            value["train_samples_per_s"]
                .as_f64()
                .is_some_and(|v| v > 0.0)
        );
        assert!(record.summary().contains("refinement:"));
        let missing = ModelSettings {
            config: "/nonexistent.json".into(),
            ..settings
        };
        assert!(measure("flex", &Device::flex(), &missing).is_err());
    }
}
