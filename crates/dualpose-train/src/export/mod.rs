//! A checkpoint's weights as safetensors, for use from PyTorch, numpy and others.
//!
//! Tensor names are the module paths of `DualPoseNet` (for example `encoder.stages.0.p.weight`)
//! or of `VINet` (`backbone.distance.stem.conv.weight`) or `TsNet`
//! (`abstraction.0.scales.0.layers.0.linear.weight`),
//! the same for every checkpoint of a configuration; [`safetensors_index`] lists them with their
//! shapes (`docs/training.md` documents the scheme). Linear weights keep Burn's `[d_in, d_out]`
//! layout (transpose them for `torch.nn.Linear`). The network configuration is written next to
//! the file (`<out>.json`).
//!
//! [`export_onnx`] writes the network itself as an ONNX graph instead.

mod onnx;

pub use onnx::{
    GraphInput, GraphValues, ITERATIVE_KIND, KINDS, OnnxSample, OnnxSource, OnnxSummary,
    export_onnx, ts_graph_inputs,
};

use std::path::{Path, PathBuf};

use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use safetensors::SafeTensors;

use crate::checkpoint;
use crate::error::{Context, Result, TrainError};

/// One tensor of a safetensors file: name, dtype, shape.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct TensorEntry {
    /// The module path.
    pub name: String,
    /// The element type (`F32`).
    pub dtype: String,
    /// The shape.
    pub shape: Vec<usize>,
}

/// What `dualpose export` prints about the safetensors file `out` of `index`: the tensor and
/// value counts, and with `list` every tensor's name, dtype and shape.
pub fn describe_index(index: &[TensorEntry], out: &Path, list: bool) -> String {
    let values: usize = index
        .iter()
        .map(|t| t.shape.iter().product::<usize>())
        .sum();
    let mut text = format!(
        "wrote {} tensors ({values} values) to {}",
        index.len(),
        out.display()
    );
    if list {
        for t in index {
            text.push_str(&format!("\n{}\t{}\t{:?}", t.name, t.dtype, t.shape));
        }
    }
    text
}

/// Every tensor in a safetensors file's header (read with the `safetensors` crate), sorted by
/// name.
pub fn safetensors_index(path: &Path) -> Result<Vec<TensorEntry>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (_, metadata) = SafeTensors::read_metadata(&bytes).map_err(|e| {
        TrainError::invalid(format!("{}: not a safetensors file: {e}", path.display()))
    })?;
    let mut out: Vec<TensorEntry> = metadata
        .tensors()
        .into_iter()
        .map(|(name, info)| TensorEntry {
            name,
            dtype: format!("{:?}", info.dtype),
            shape: info.shape.clone(),
        })
        .collect();
    out.sort();
    Ok(out)
}

/// Writes the weights of the checkpoint at `from` (a checkpoint folder, its `model.bpk`, or a
/// run folder) to `out`, atomically, loading them on `device`, and the configuration to
/// `<out>.json`. The checkpoint's kind picks the network: DualPoseNet's, VI-Net's rotation
/// network (`kind = "vinet"` beside its fields in the configuration file) or its
/// translation-and-size network (`kind = "vinet-ts"`, the run's `ts/` folder).
pub fn export(from: &Path, out: &Path, device: &Device) -> Result<()> {
    let dir = checkpoint::resolve(from)?;
    let with_kind = |config: serde_json::Value, kind: &str| {
        let mut config = config;
        if let Some(fields) = config.as_object_mut() {
            fields.insert("kind".into(), kind.into());
        }
        config
    };
    match checkpoint::model_kind(&dir)?.as_str() {
        crate::vinet::KIND => {
            let (model, state) = crate::vinet::load_vinet(&dir, device)?;
            let config = with_kind(serde_json::to_value(&state.model)?, crate::vinet::KIND);
            write_export(&model, &config, out)
        }
        crate::vinet::ts::KIND => {
            let (model, state) = crate::vinet::ts::load_ts(&dir, device)?;
            let config = with_kind(serde_json::to_value(&state.model)?, crate::vinet::ts::KIND);
            write_export(&model, &config, out)
        }
        _ => {
            let (model, state) = checkpoint::load_model(&dir, device)?;
            write_export(&model, &serde_json::to_value(&state.model)?, out)
        }
    }
}

/// Writes `model` as safetensors to `out` and `config` to `<out>.json`, both atomically.
fn write_export<M: ModuleSnapshot>(
    model: &M,
    config: &serde_json::Value,
    out: &Path,
) -> Result<()> {
    let folder = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let temporary = dualpose_io::temporary_file_in(&folder)
        .with_context(|| format!("creating a temporary file in {}", folder.display()))?;
    let mut store = SafetensorsStore::from_file(temporary.path().to_path_buf()).overwrite(true);
    model
        .save_into(&mut store)
        .map_err(|e| TrainError::invalid(format!("writing {}: {e}", temporary.path().display())))?;
    temporary
        .persist(out)
        .map_err(|e| e.error)
        .with_context(|| format!("writing {}", out.display()))?;
    let config_path = PathBuf::from(format!("{}.json", out.display()));
    dualpose_data::write_atomically(
        &config_path,
        serde_json::to_string_pretty(config)?.as_bytes(),
    )?;
    Ok(())
}
