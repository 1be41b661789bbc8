//! `dualpose bench vinet`: VI-Net's training samples/s, batch-1 inference latency and where the
//! forward's time goes (the spherical FPN, the V-branch, the I-branch and its resampling
//! tables), its translation-and-size network ([`crate::vinet_ts`]), with the peak resident
//! memory. `scripts/vinet_cost.sh` runs it beside `bench
//! model` for DualPoseNet's presets.

use std::time::Instant;

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::Distribution;
use dualpose_model::vinet::inplane::ResampleTable;
use dualpose_model::vinet::loss::{VIEWPOINT_WEIGHT, VINetTargets, vinet_loss};
use dualpose_model::vinet::target::RotationTarget;
use dualpose_model::vinet::{VINet, VINetConfig, VINetInput, ViewpointBins};
use serde::Serialize;

use crate::vinet_layers::ConvShape;
use crate::vinet_training::{timed_training_steps, trainable_params};
use crate::vinet_ts::TsRecord;
use crate::{Result, bail, median_seconds, peak_rss_mib, sync};
use dualpose_model::vinet::layers::profile;

/// What `dualpose bench vinet` measures.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct VINetSettings {
    /// `paper` or `small`.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = VINetSettings::default().config))]
    pub config: String,
    /// Training batch size.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = VINetSettings::default().batch))]
    pub batch: usize,
    /// Timed repetitions per measurement (after one warm-up run).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = VINetSettings::default().iters))]
    pub iters: usize,
    /// Points per instance of the translation-and-size network (official `sample_num` 2048).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = VINetSettings::default().points))]
    pub points: usize,
}

impl Default for VINetSettings {
    fn default() -> Self {
        Self {
            config: "small".into(),
            batch: 8,
            iters: 3,
            points: 2048,
        }
    }
}

/// The result (the JSON record of `bench vinet --json`).
#[derive(Debug, Clone, Serialize)]
#[allow(missing_docs)]
pub struct VINetRecord {
    pub config: String,
    pub backend: String,
    pub threads: usize,
    /// Trainable parameters (without the batch norms' running statistics).
    pub params: usize,
    pub batch: usize,
    /// Whole training steps (forward, loss, backward, the fused host Adam in PyTorch's form).
    pub train_samples_per_s: f64,
    pub train_step_s: f64,
    /// Forward and loss alone, on the autodiff device (batch statistics).
    pub train_forward_s: f64,
    /// Forward, loss and backward.
    pub train_forward_backward_s: f64,
    /// The batch-1 forward of inference (running statistics, the predicted bins).
    pub infer_ms_per_instance: f64,
    /// Parts of the batch-1 forward, each timed alone.
    pub infer_parts_ms: InferParts,
    /// Every SPA-SConv convolution of the batch-1 forward, timed alone, by shape.
    pub infer_convolutions: Vec<ConvShape>,
    /// Building one viewpoint's 3-nearest-neighbour resampling table (the first use of a bin
    /// pair; later uses read the process-wide cache).
    pub resample_table_ms: f64,
    /// The translation-and-size network of the same preset.
    pub translation_size: TsRecord,
    /// The process's peak resident memory so far (MiB), from `/proc/self/status`.
    pub peak_rss_mib: f64,
}

/// Milliseconds of each part of a batch-1 forward.
#[derive(Debug, Clone, Serialize)]
pub struct InferParts {
    /// The two encoders, the fusion and the pyramid.
    pub backbone: f64,
    /// The V-branch (both classifiers).
    pub viewpoint: f64,
    /// The I-branch: resampling (tables cached), convolutions, MLP, 6D.
    pub in_plane: f64,
}

fn random_input(config: &VINetConfig, batch: usize, device: &Device) -> VINetInput {
    let n = config.grid;
    VINetInput {
        dis: Tensor::random([batch, 1, n, n], Distribution::Uniform(0.0, 0.6), device),
        rgb: Tensor::random([batch, 3, n, n], Distribution::Uniform(0.0, 1.0), device),
    }
}

/// Bins and targets spread over the sphere, one per instance.
fn targets(
    config: &VINetConfig,
    batch: usize,
    device: &Device,
) -> (Vec<ViewpointBins>, VINetTargets) {
    let m = config.bins();
    let bins: Vec<ViewpointBins> = (0..batch)
        .map(|i| ViewpointBins {
            azimuth: (7 * i) % m,
            colatitude: (3 * i + 1) % m,
        })
        .collect();
    let rotations: Vec<RotationTarget> = bins
        .iter()
        .map(|&bins| RotationTarget {
            rotation: bins.rotation(m),
            bins,
        })
        .collect();
    (bins, VINetTargets::new(&rotations, m, device))
}

/// The inference's parts on one instance, in milliseconds: backbone, viewpoint heads, in-plane
/// head (at one probe viewpoint).
fn infer_parts(model: &VINet, single: &VINetInput, iters: usize) -> Result<InferParts> {
    let ms = |f: &mut dyn FnMut() -> Result<()>| median_seconds(iters, f).map(|s| s * 1e3);
    let features = model
        .backbone
        .forward(single.dis.clone(), single.rgb.clone());
    let backbone = ms(&mut || {
        sync(
            model
                .backbone
                .forward(single.dis.clone(), single.rgb.clone()),
        )
        .map(|_| ())
    })?;
    let viewpoint = ms(&mut || {
        let (a, c) = model.viewpoint.forward(features.clone());
        sync(a + c).map(|_| ())
    })?;
    let probe = [ViewpointBins {
        azimuth: 1,
        colatitude: 2,
    }];
    let in_plane = ms(&mut || sync(model.in_plane.forward(features.clone(), &probe)).map(|_| ()))?;
    Ok(InferParts {
        backbone,
        viewpoint,
        in_plane,
    })
}

/// Milliseconds to build one viewpoint's resampling table on `m` bins (the mean of four).
fn resample_table_ms(m: usize) -> f64 {
    let start = Instant::now();
    let tables = 4;
    for k in 0..tables {
        let bins = ViewpointBins {
            azimuth: k,
            colatitude: m - 1 - k,
        };
        std::hint::black_box(ResampleTable::new(&bins.rotation(m), m));
    }
    start.elapsed().as_secs_f64() * 1e3 / tables as f64
}

/// Measures VI-Net of `settings` on `base` (a plain device, named `backend`).
pub fn measure(backend: &str, base: &Device, settings: &VINetSettings) -> Result<VINetRecord> {
    if settings.batch == 0 {
        bail!("--batch must be at least 1");
    }
    let Some(config) = VINetConfig::preset(&settings.config) else {
        bail!(
            "--config {}: expected one of {}",
            settings.config,
            VINetConfig::PRESETS.join(", ")
        );
    };
    let device = base.clone().autodiff();
    let model = config.init_seeded(0, &device)?;
    let params = trainable_params(&model);
    let input = random_input(&config, settings.batch, &device);
    let (bins, targets) = targets(&config, settings.batch, &device);
    let loss = |model: &VINet| {
        let out = model.forward(input.clone(), Some(&bins));
        vinet_loss(&out, &targets, VIEWPOINT_WEIGHT).total
    };
    let train_forward_s = median_seconds(settings.iters, || sync(loss(&model)).map(|_| ()))?;
    let train_forward_backward_s = median_seconds(settings.iters, || {
        let grads = GradientsParams::from_grads(loss(&model).backward(), &model);
        std::hint::black_box(grads);
        Ok(())
    })?;
    let (train_step_s, model) = timed_training_steps(model, loss, base, settings.iters)?;
    let model = model.valid();

    let single = random_input(&config, 1, base);
    let infer_s = median_seconds(settings.iters, || {
        sync(model.forward(single.clone(), None).rotation).map(|_| ())
    })?;
    let (_, timings) = profile::convolutions(|| sync(model.forward(single.clone(), None).rotation));
    let infer_convolutions = crate::vinet_layers::group(&timings, infer_s * 1e3);
    let infer_parts_ms = infer_parts(&model, &single, settings.iters)?;
    let resample_table_ms = resample_table_ms(config.bins());
    let translation_size = crate::vinet_ts::measure(
        &settings.config,
        base,
        settings.batch,
        settings.points,
        settings.iters,
    )?;
    Ok(VINetRecord {
        config: settings.config.clone(),
        backend: backend.to_string(),
        threads: rayon::current_num_threads(),
        params,
        batch: settings.batch,
        train_samples_per_s: settings.batch as f64 / train_step_s,
        train_step_s,
        train_forward_s,
        train_forward_backward_s,
        infer_ms_per_instance: infer_s * 1e3,
        infer_parts_ms,
        infer_convolutions,
        resample_table_ms,
        translation_size,
        peak_rss_mib: peak_rss_mib(),
    })
}

impl VINetRecord {
    /// The printed summary.
    pub fn summary(&self) -> String {
        let p = &self.infer_parts_ms;
        format!(
            "VI-Net {} on {} ({} threads): {} parameters\n\
             training, batch {}: {:.2} samples/s ({:.3} s per step: forward {:.3} s, forward + backward {:.3} s)\n\
             inference, batch 1: {:.1} ms per instance (backbone {:.1} ms, V-branch {:.1} ms, I-branch {:.1} ms); a new resampling table {:.1} ms\n\
             convolutions of the batch-1 forward (each timed alone):\n{}\
             {}\n\
             peak resident memory {:.0} MiB",
            self.config,
            self.backend,
            self.threads,
            self.params,
            self.batch,
            self.train_samples_per_s,
            self.train_step_s,
            self.train_forward_s,
            self.train_forward_backward_s,
            self.infer_ms_per_instance,
            p.backbone,
            p.viewpoint,
            p.in_plane,
            self.resample_table_ms,
            crate::vinet_layers::table(&self.infer_convolutions),
            self.translation_size.summary(),
            self.peak_rss_mib
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vinet_benchmark_measures_a_small_network_and_refuses_bad_settings() {
        let device = Device::flex();
        let settings = VINetSettings {
            config: "small".into(),
            batch: 2,
            iters: 1,
            points: 256,
        };
        let record = measure("flex", &device, &settings).expect("measured");
        assert!(record.params > 100_000);
        assert!(record.train_samples_per_s > 0.0 && record.infer_ms_per_instance > 0.0);
        let ts = &record.translation_size;
        assert!(ts.params > 10_000 && ts.points == 256);
        assert!(ts.train_samples_per_s > 0.0 && ts.neighbourhoods_s > 0.0);
        let json = serde_json::to_value(&record).unwrap();
        for key in [
            "train_step_s",
            "infer_parts_ms",
            "resample_table_ms",
            "translation_size",
            "peak_rss_mib",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
        let bad = VINetSettings {
            config: "huge".into(),
            ..settings.clone()
        };
        assert!(
            measure("flex", &device, &bad)
                .unwrap_err()
                .to_string()
                .contains("huge")
        );
        let empty = VINetSettings {
            batch: 0,
            ..settings
        };
        assert!(measure("flex", &device, &empty).is_err());
    }
}
