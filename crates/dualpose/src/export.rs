//! `dualpose export`: a checkpoint's weights as safetensors, for use from PyTorch and others.
//!
//! Tensor names are the module paths of `DualPoseNet` (for example
//! `encoder.stages.0.p_block.conv.weight`), the same for every checkpoint of a configuration;
//! `--list` prints them with their shapes. Linear weights keep Burn's `[d_in, d_out]` layout
//! (transpose them for `torch.nn.Linear`). The network configuration is written next to the file
//! (`<out>.json`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::store::{ModuleSnapshot, SafetensorsStore};
use clap::Args;

use crate::backend::device_for;
use crate::checkpoint;

/// Options of `dualpose export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// A checkpoint folder, its `model.bpk`, or a run folder (its newest checkpoint).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Output `.safetensors` file.
    #[arg(long)]
    out: PathBuf,
    /// Print every tensor name with its dtype and shape.
    #[arg(long)]
    list: bool,
}

/// `(name, dtype, shape)` of every tensor in a safetensors file's header.
pub fn safetensors_index(path: &Path) -> Result<Vec<(String, String, Vec<usize>)>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.len() < 8 {
        bail!("{}: too short for safetensors", path.display());
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&bytes[..8]);
    let n = usize::try_from(u64::from_le_bytes(len))?;
    let header = bytes
        .get(8..8 + n)
        .with_context(|| format!("{}: header runs past the end", path.display()))?;
    let json: serde_json::Value = serde_json::from_slice(header)
        .with_context(|| format!("{}: header is not JSON", path.display()))?;
    let mut out = Vec::new();
    if let Some(map) = json.as_object() {
        for (name, info) in map {
            if name == "__metadata__" {
                continue;
            }
            let dtype = info["dtype"].as_str().unwrap_or("?").to_string();
            let shape = info["shape"]
                .as_array()
                .map(|s| {
                    s.iter()
                        .filter_map(|d| d.as_u64())
                        .map(|d| d as usize)
                        .collect()
                })
                .unwrap_or_default();
            out.push((name.clone(), dtype, shape));
        }
    }
    out.sort();
    Ok(out)
}

/// Writes the weights of the checkpoint at `from` to `out` (atomically) and the configuration
/// to `<out>.json`.
pub fn export(from: &Path, out: &Path) -> Result<()> {
    let dir = checkpoint::resolve(from)?;
    let device = device_for("flex")?;
    let (model, state) = checkpoint::load_model(&dir, &device)?;
    let file_name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "model.safetensors".into());
    let temporary = out.with_file_name(format!(".{file_name}.tmp{}", std::process::id()));
    let mut store = SafetensorsStore::from_file(temporary.clone()).overwrite(true);
    model
        .save_into(&mut store)
        .map_err(|e| anyhow::anyhow!("writing {}: {e:?}", temporary.display()))?;
    std::fs::rename(&temporary, out).with_context(|| format!("writing {}", out.display()))?;
    let config_path = PathBuf::from(format!("{}.json", out.display()));
    dualpose_data::write_atomically(
        &config_path,
        serde_json::to_string_pretty(&state.model)?.as_bytes(),
    )?;
    Ok(())
}

/// Runs `dualpose export`.
pub fn run(args: ExportArgs) -> Result<()> {
    export(&args.checkpoint, &args.out)?;
    let index = safetensors_index(&args.out)?;
    let values: usize = index
        .iter()
        .map(|(_, _, s)| s.iter().product::<usize>())
        .sum();
    println!(
        "wrote {} tensors ({values} values) to {}",
        index.len(),
        args.out.display()
    );
    if args.list {
        for (name, dtype, shape) in index {
            println!("{name}\t{dtype}\t{shape:?}");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::TrainerState;
    use burn::prelude::*;
    use dualpose_data::loader::SamplerState;
    use dualpose_model::optim::FusedAdam;
    use dualpose_model::{DualPoseNetConfig, PoseInput};

    #[test]
    fn exported_weights_load_into_a_fresh_network_with_equal_outputs() {
        let dir = std::env::temp_dir().join(format!("dualpose-export-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let device = device_for("flex").unwrap();
        let config = DualPoseNetConfig::small();
        device.seed(1);
        let model = config.init(&device).unwrap();
        let state = TrainerState {
            step: 3,
            sampler: SamplerState {
                seed: 0,
                epoch: 0,
                position: 0,
            },
            model: config.clone(),
        };
        let saved = checkpoint::save(
            &dir.join("checkpoints"),
            &model,
            &FusedAdam::default(),
            &state,
            1,
        )
        .unwrap();
        let out = dir.join("m.safetensors");
        export(&dir, &out).unwrap();
        let index = safetensors_index(&out).unwrap();
        assert!(index.iter().any(|(n, _, _)| n.starts_with("encoder.")));
        let total: usize = index
            .iter()
            .map(|(_, _, s)| s.iter().product::<usize>())
            .sum();
        assert_eq!(total, model.num_params());

        device.seed(2);
        let mut fresh = config.init(&device).unwrap();
        let mut store = SafetensorsStore::from_file(out.clone());
        fresh.load_from(&mut store).unwrap();
        let (n, p) = (config.grid, config.n_points);
        let input = PoseInput::from_batch_major(
            Tensor::random(
                [2, n, n, 1],
                burn::tensor::Distribution::Uniform(0.0, 0.2),
                &device,
            ),
            Tensor::random(
                [2, n, n, 3],
                burn::tensor::Distribution::Uniform(-0.5, 0.5),
                &device,
            ),
            Tensor::random(
                [2, p, 3],
                burn::tensor::Distribution::Uniform(-0.1, 0.1),
                &device,
            ),
        );
        let a = model
            .forward(input.clone())
            .quaternion
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let b = fresh
            .forward(input)
            .quaternion
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(a, b);
        // The checkpoint itself reloads too.
        let (reloaded, s) = checkpoint::load_model(&saved, &device).unwrap();
        assert_eq!(s.step, 3);
        assert_eq!(reloaded.num_params(), model.num_params());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
