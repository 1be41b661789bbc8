//! Speed measurements of dualpose, behind `dualpose bench`:
//!
//! - [`sht`]: one spherical convolution layer (forward + backward) and the transforms alone, with
//!   the dense and the separated transform;
//! - [`model`]: DualPoseNet's training samples/s, inference latency and refinement time;
//! - [`forward`]: DualPoseNet's inference forward at several batch sizes (beside onnxruntime);
//! - [`vinet`]: VI-Net's training samples/s, inference latency and its parts, peak memory;
//! - [`metrics`]: the NOCS evaluator on generated result frames;
//! - [`data`]: dataset generation, cache preparation and the training loader.
//!
//! Each module has a settings type (with the command line's defaults; `clap::Args` with the
//! `clap` feature), a function that measures and returns a record whose fields are the keys of
//! the JSON file `--json` writes, and a summary text the command prints.

#![deny(missing_docs)]

pub mod data;
pub mod forward;
pub mod memory;
pub mod metrics;
pub mod model;
pub mod sht;
pub mod vinet;
pub mod vinet_layers;
mod vinet_training;
pub mod vinet_ts;

use std::path::Path;
use std::time::Instant;

use burn::tensor::Tensor;
pub use dualpose_train::{Result, TrainError};
use serde::Serialize;

/// Returns early with a [`TrainError::Invalid`] built by `format!`.
macro_rules! bail {
    ($($arg:tt)*) => {
        return Err(dualpose_train::TrainError::invalid(format!($($arg)*)))
    };
}
pub(crate) use bail;

/// Median wall time of `iters` runs of `f`, after one warm-up run.
pub fn median_seconds(iters: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters.max(1) {
        let start = Instant::now();
        f()?;
        times.push(start.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// Forces the device to finish the work behind `t` by reading one value.
pub(crate) fn sync<const D: usize>(t: Tensor<D>) -> Result<f32> {
    t.sum()
        .into_data()
        .try_to_vec_as::<f32>()
        .map_err(|e| TrainError::invalid(format!("reading a benchmark result: {e:?}")))?
        .first()
        .copied()
        .ok_or_else(|| TrainError::invalid("empty benchmark result"))
}

/// Writes `value` as pretty JSON to `path`, atomically.
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    dualpose_io::write_atomically(path, text.as_bytes()).map_err(|e| {
        TrainError::invalid(format!(
            "writing benchmark results to {}: {e}",
            path.display()
        ))
    })
}

/// The peak resident memory of this process in MiB (0 where `/proc` is not there).
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kib| kib / 1024.0)
}

/// The cores rayon and the machine offer.
pub(crate) fn cores() -> usize {
    std::thread::available_parallelism()
        .map(usize::from)
        .unwrap_or(1)
}
