//! What the golden tests share: reading a fixture's float32 safetensors, tensors in and out,
//! and the relative error with its assertion.

#![allow(dead_code)] // Each test binary uses its own part.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use safetensors::SafeTensors;

/// A tensor's shape and values.
pub type Values = (Vec<usize>, Vec<f32>);

/// The tensors of a fixture by name.
pub type Golden = BTreeMap<String, Values>;

/// `name` in the fixture folder `tests/fixtures/<folder>` of the workspace.
pub fn fixture(folder: &str, name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(folder)
        .join(name)
}

/// The configuration a fixture folder's `config.json` holds.
pub fn fixture_config<T: serde::de::DeserializeOwned>(folder: &str) -> T {
    let text = std::fs::read_to_string(fixture(folder, "config.json")).expect("config");
    serde_json::from_str(&text).expect("config JSON")
}

/// `model` with the weights of a fixture folder's `weights.safetensors`.
pub fn with_fixture_weights<M: burn::store::ModuleSnapshot>(folder: &str, mut model: M) -> M {
    model
        .load_from(&mut burn::store::SafetensorsStore::from_file(fixture(
            folder,
            "weights.safetensors",
        )))
        .expect("the fixture weights");
    model
}

/// The float32 tensors of a safetensors file.
pub fn read_golden(path: &Path) -> Golden {
    let bytes = std::fs::read(path).expect("golden fixture");
    let tensors = SafeTensors::deserialize(&bytes).expect("safetensors");
    tensors
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let values = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            (name, (view.shape().to_vec(), values))
        })
        .collect()
}

/// A golden tensor on `device`.
pub fn tensor<const D: usize>(golden: &Values, device: &Device) -> Tensor<D> {
    let (shape, values) = golden;
    Tensor::from_data(TensorData::new(values.clone(), shape.clone()), device)
}

/// A tensor's shape and values.
pub fn values<const D: usize>(t: Tensor<D>) -> Values {
    let dims = t.dims().to_vec();
    let values = t.into_data().convert::<f32>().try_to_vec::<f32>();
    (dims, values.expect("f32 values"))
}

/// `max |got - want| / max |want|`, after checking the shapes.
pub fn relative_error(name: &str, got: &Values, want: &Values) -> f64 {
    assert_eq!(got.0, want.0, "{name}: shape");
    let scale = want.1.iter().fold(0.0f64, |m, v| m.max(f64::from(v.abs())));
    let worst = got
        .1
        .iter()
        .zip(&want.1)
        .fold(0.0f64, |m, (a, b)| m.max(f64::from((a - b).abs())));
    assert!(
        scale > 0.0,
        "{name}: an all-zero golden tensor tests nothing"
    );
    worst / scale
}

/// Every error within `tolerance` (and none NaN); prints the worst.
pub fn assert_within_tolerance(backend: &str, errors: &BTreeMap<String, f64>, tolerance: f64) {
    let failed: Vec<String> = errors
        .iter()
        .filter(|(_, e)| e.is_nan() || **e > tolerance)
        .map(|(name, e)| format!("{name}: {e:.2e}"))
        .collect();
    let worst = errors.values().fold(0.0f64, |m, e| m.max(*e));
    assert!(
        failed.is_empty(),
        "{backend}: {} of {} tensors beyond {tolerance:e}: {failed:?}",
        failed.len(),
        errors.len()
    );
    eprintln!(
        "{backend}: {} tensors, worst relative error {worst:.2e}",
        errors.len()
    );
}

/// Every error within `loose`, and those outside training mode (names not starting `train.`,
/// `loss.` or `running.`) within `strict`: for backends whose float32 arithmetic batch
/// normalisation over a fixture's few instances amplifies in training mode.
pub fn assert_within_tolerance_by_mode(
    backend: &str,
    errors: &BTreeMap<String, f64>,
    strict: f64,
    loose: f64,
) {
    assert_within_tolerance(backend, errors, loose);
    let training = |name: &str| {
        ["train.", "loss.", "running."]
            .iter()
            .any(|p| name.starts_with(p))
    };
    let outside: BTreeMap<String, f64> = errors
        .iter()
        .filter(|(name, _)| !training(name))
        .map(|(name, e)| (name.clone(), *e))
        .collect();
    assert_within_tolerance(
        &format!("{backend}, outside training mode"),
        &outside,
        strict,
    );
}
