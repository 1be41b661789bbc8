//! `dualpose bench sht`: one spherical convolution layer (forward + backward) and the
//! transforms alone, with the dense and the separated transform.

use burn::prelude::*;
use burn::tensor::Distribution;
use dualpose_model::ModelError;
use dualpose_sphere::{SphereTransform, SphericalConvConfig, TransformKind};
use dualpose_train::Context;
use serde::Serialize;

use crate::{Result, TrainError, median_seconds, sync};

/// What `dualpose bench sht` measures on each backend.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct ShtSettings {
    /// Grid sizes n (repeatable).
    #[cfg_attr(feature = "clap", arg(long = "grid", default_values_t = ShtSettings::default().grids))]
    pub grids: Vec<usize>,
    /// Batch size B.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ShtSettings::default().batch))]
    pub batch: usize,
    /// Input channels of the layer.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ShtSettings::default().channels_in))]
    pub channels_in: usize,
    /// Output channels of the layer.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ShtSettings::default().channels_out))]
    pub channels_out: usize,
    /// Timed repetitions per measurement (after one warm-up run).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = ShtSettings::default().iters))]
    pub iters: usize,
}

impl Default for ShtSettings {
    fn default() -> Self {
        Self {
            grids: vec![64, 32, 16],
            batch: 64,
            channels_in: 16,
            channels_out: 32,
            iters: 3,
        }
    }
}

/// One measured configuration (a JSON record of `bench sht --json`).
#[derive(Debug, Clone, Serialize)]
pub struct ShtRecord {
    /// The backend's name.
    pub backend: String,
    /// Grid size n.
    pub grid: usize,
    /// `dense` or `separated`.
    pub transform: String,
    /// Batch size.
    pub batch: usize,
    /// Input channels.
    pub channels_in: usize,
    /// Output channels.
    pub channels_out: usize,
    /// Median seconds of one forward + backward pass of the layer.
    pub conv_fwd_bwd_s: f64,
    /// Maps per second of the forward transform (analysis) of `batch * channels_in` maps.
    pub analysis_maps_per_s: f64,
    /// Maps per second of the inverse transform (synthesis) of `batch * channels_in` maps.
    pub synthesis_maps_per_s: f64,
}

/// Measures every grid of `settings` with both transforms on `device` (named `backend`).
pub fn measure(backend: &str, device: &Device, settings: &ShtSettings) -> Result<Vec<ShtRecord>> {
    let mut records = Vec::new();
    for &grid in &settings.grids {
        for kind in [TransformKind::Dense, TransformKind::Separated] {
            let record = measure_one(backend, device, grid, kind, settings)
                .with_context(|| format!("benchmarking {backend} n = {grid} {kind}"))?;
            records.push(record);
        }
    }
    Ok(records)
}

/// The table of `records`, with the separated/dense ratios of each grid below it.
pub fn table(records: &[ShtRecord]) -> String {
    let mut text = format!(
        "{:<8} {:>4} {:<9} {:>16} {:>18} {:>18}\n",
        "backend", "n", "transform", "conv fwd+bwd ms", "analysis maps/s", "synthesis maps/s"
    );
    for r in records {
        text += &format!(
            "{:<8} {:>4} {:<9} {:>16.1} {:>18.0} {:>18.0}\n",
            r.backend,
            r.grid,
            r.transform,
            r.conv_fwd_bwd_s * 1e3,
            r.analysis_maps_per_s,
            r.synthesis_maps_per_s
        );
    }
    text.push('\n');
    for pair in records.chunks(2) {
        if let [dense, separated] = pair {
            text += &format!(
                "{} n = {}: separated is {:.2}x dense for conv fwd+bwd, {:.2}x for analysis, {:.2}x for synthesis\n",
                dense.backend,
                dense.grid,
                dense.conv_fwd_bwd_s / separated.conv_fwd_bwd_s,
                separated.analysis_maps_per_s / dense.analysis_maps_per_s,
                separated.synthesis_maps_per_s / dense.synthesis_maps_per_s
            );
        }
    }
    text
}

fn measure_one(
    backend: &str,
    device: &Device,
    grid: usize,
    kind: TransformKind,
    settings: &ShtSettings,
) -> Result<ShtRecord> {
    let (batch, c_in) = (settings.batch, settings.channels_in);
    let autodiff = device.clone().autodiff();
    let layer = SphericalConvConfig::new(grid, c_in, settings.channels_out)
        .with_transform(kind)
        .init(&autodiff)
        .map_err(ModelError::from)?;
    let input = Tensor::<4>::random(
        [grid, grid, batch, c_in],
        Distribution::Uniform(-1.0, 1.0),
        &autodiff,
    );
    let conv_fwd_bwd_s = median_seconds(settings.iters, || {
        let loss = layer.forward(input.clone()).powi_scalar(2).mean();
        let grads = loss.backward();
        let grad = layer
            .weight
            .val()
            .grad(&grads)
            .ok_or_else(|| TrainError::invalid("no gradient reached the weights"))?;
        sync(grad)?;
        Ok(())
    })?;

    let transform = SphereTransform::new(grid, kind, device).map_err(ModelError::from)?;
    let maps = Tensor::<4>::random(
        [grid, grid, batch, c_in],
        Distribution::Uniform(-1.0, 1.0),
        device,
    );
    let spectrum = transform.analysis(maps.clone());
    let map_count = (batch * c_in) as f64;
    let analysis_s = median_seconds(settings.iters, || {
        sync(transform.analysis(maps.clone()))?;
        Ok(())
    })?;
    let synthesis_s = median_seconds(settings.iters, || {
        sync(transform.synthesis(spectrum.clone()))?;
        Ok(())
    })?;
    Ok(ShtRecord {
        backend: backend.to_string(),
        grid,
        transform: kind.to_string(),
        batch,
        channels_in: c_in,
        channels_out: settings.channels_out,
        conv_fwd_bwd_s,
        analysis_maps_per_s: map_count / analysis_s,
        synthesis_maps_per_s: map_count / synthesis_s,
    })
}

#[cfg(all(test, feature = "flex"))]
mod tests {
    use super::*;

    fn small() -> ShtSettings {
        ShtSettings {
            grids: vec![8, 4],
            batch: 2,
            channels_in: 2,
            channels_out: 3,
            iters: 1,
        }
    }

    #[test]
    fn sht_bench_measures_every_configuration_and_writes_json() {
        let records = measure("flex", &Device::flex(), &small()).unwrap();
        assert_eq!(records.len(), 2 * 2);
        let dir = tempfile_dir("sht");
        let path = dir.join("sht.json");
        crate::write_json(&path, &records).unwrap();
        let written: Vec<serde_json::Value> =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        for record in &written {
            for key in [
                "conv_fwd_bwd_s",
                "analysis_maps_per_s",
                "synthesis_maps_per_s",
            ] {
                let value = record[key].as_f64().unwrap();
                assert!(value.is_finite() && value > 0.0, "{key} = {value}");
            }
        }
        assert!(table(&records).contains("separated is"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn invalid_grid_is_reported_with_context() {
        let settings = ShtSettings {
            grids: vec![6, 3],
            ..small()
        };
        let err = measure("flex", &Device::flex(), &settings)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("n = 3") && err.contains("grid size 3"),
            "{err}"
        );
    }

    fn tempfile_dir(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("dualpose-bench-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }
}
