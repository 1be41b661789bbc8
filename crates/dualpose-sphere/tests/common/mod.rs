//! Helpers shared by the Burn-backed tests.
#![allow(dead_code)]

use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Every CPU backend compiled into this test build, by name.
pub fn cpu_devices() -> Vec<(&'static str, Device)> {
    let mut devices = Vec::new();
    #[cfg(feature = "flex")]
    devices.push(("flex", Device::flex()));
    #[cfg(feature = "ndarray")]
    {
        #[allow(deprecated)] // deprecated since burn 0.22.0 in favour of flex, still supported
        let device = Device::ndarray();
        devices.push(("ndarray", device));
    }
    assert!(
        !devices.is_empty(),
        "build the tests with the flex or ndarray feature"
    );
    devices
}

/// The first CPU backend (flex when compiled in).
pub fn cpu_device() -> Device {
    cpu_devices().remove(0).1
}

/// Uniform random values in [-1, 1).
pub fn random_values(len: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..len).map(|_| rng.random_range(-1.0..1.0)).collect()
}

/// f64 host values as an f32 tensor of the given shape.
pub fn tensor<const D: usize>(values: &[f64], shape: [usize; D], device: &Device) -> Tensor<D> {
    let data: Vec<f32> = values.iter().map(|&v| v as f32).collect();
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// A tensor's values as f64.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .try_to_vec_as::<f64>()
        .expect("readable float tensor")
}

pub fn max_abs(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, v| m.max(v.abs()))
}

pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Packs per-(batch, channel) maps `[n*n]` (layout `[lon, colat]`) into a grid-major
/// `[n, n, B, C]` buffer. `maps[b * channels + c]`.
pub fn pack_maps(n: usize, batch: usize, channels: usize, maps: &[Vec<f64>]) -> Vec<f64> {
    let mut out = vec![0.0; n * n * batch * channels];
    for b in 0..batch {
        for c in 0..channels {
            let map = &maps[b * channels + c];
            for p in 0..n * n {
                out[(p * batch + b) * channels + c] = map[p];
            }
        }
    }
    out
}

/// Inverse of [`pack_maps`].
pub fn unpack_maps(n: usize, batch: usize, channels: usize, packed: &[f64]) -> Vec<Vec<f64>> {
    let mut maps = vec![vec![0.0; n * n]; batch * channels];
    for b in 0..batch {
        for c in 0..channels {
            for p in 0..n * n {
                maps[b * channels + c][p] = packed[(p * batch + b) * channels + c];
            }
        }
    }
    maps
}
