//! Checkpoints: `checkpoints/step-<N>/` holding `model.bpk` (burnpack, which keeps parameter
//! ids), `optim.bin` (the fused Adam moments) and `state.json` (step, data order, the model
//! configuration). A checkpoint is written into a temporary folder and renamed, so a folder
//! named `step-<N>` is always complete.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::tensor::Device;
use dualpose_data::loader::SamplerState;
use dualpose_model::optim::FusedAdam;
use dualpose_model::{DualPoseNet, DualPoseNetConfig};
use serde::{Deserialize, Serialize};

/// `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainerState {
    /// Steps completed.
    pub step: usize,
    /// Data order after those steps.
    pub sampler: SamplerState,
    /// The network configuration of the weights.
    pub model: DualPoseNetConfig,
}

/// The folder of the checkpoint at `step`.
pub fn step_dir(checkpoints: &Path, step: usize) -> PathBuf {
    checkpoints.join(format!("step-{step:08}"))
}

/// Complete checkpoints (folders `step-<N>` with a `state.json`), oldest first.
pub fn list(checkpoints: &Path) -> Result<Vec<(usize, PathBuf)>> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir(checkpoints) else {
        return Ok(found);
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(step) = name
            .strip_prefix("step-")
            .and_then(|s| s.parse::<usize>().ok())
            && entry.path().join("state.json").is_file()
        {
            found.push((step, entry.path()));
        }
    }
    found.sort();
    Ok(found)
}

/// Writes a checkpoint atomically and keeps only the newest `keep`.
pub fn save(
    checkpoints: &Path,
    model: &DualPoseNet,
    optimizer: &FusedAdam,
    state: &TrainerState,
    keep: usize,
) -> Result<PathBuf> {
    std::fs::create_dir_all(checkpoints)
        .with_context(|| format!("creating {}", checkpoints.display()))?;
    let target = step_dir(checkpoints, state.step);
    let temporary = checkpoints.join(format!(".step-{:08}.tmp{}", state.step, std::process::id()));
    let _ = std::fs::remove_dir_all(&temporary);
    std::fs::create_dir_all(&temporary)
        .with_context(|| format!("creating {}", temporary.display()))?;
    model
        .clone()
        .save_file(temporary.join("model.bpk"))
        .map_err(|e| anyhow::anyhow!("writing {}: {e:?}", temporary.join("model.bpk").display()))?;
    std::fs::write(temporary.join("optim.bin"), optimizer.to_bytes())
        .with_context(|| format!("writing {}", temporary.join("optim.bin").display()))?;
    std::fs::write(
        temporary.join("state.json"),
        serde_json::to_string_pretty(state)?,
    )
    .with_context(|| format!("writing {}", temporary.join("state.json").display()))?;
    if target.exists() {
        std::fs::remove_dir_all(&target)
            .with_context(|| format!("replacing {}", target.display()))?;
    }
    std::fs::rename(&temporary, &target)
        .with_context(|| format!("renaming {} to {}", temporary.display(), target.display()))?;
    let all = list(checkpoints)?;
    if all.len() > keep {
        for (_, old) in &all[..all.len() - keep] {
            let _ = std::fs::remove_dir_all(old);
        }
    }
    Ok(target)
}

/// Reads `state.json` of a checkpoint folder.
pub fn read_state(dir: &Path) -> Result<TrainerState> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading {} (is this a checkpoint folder?)", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// The checkpoint folder of a path: the folder itself, a run folder (its newest checkpoint), or
/// a `model.bpk` inside a checkpoint.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if path.join("state.json").is_file() {
        return Ok(path.to_path_buf());
    }
    if path.file_name().is_some_and(|n| n == "model.bpk")
        && let Some(parent) = path.parent()
        && parent.join("state.json").is_file()
    {
        return Ok(parent.to_path_buf());
    }
    let newest = list(&path.join("checkpoints"))?.pop();
    match newest {
        Some((_, dir)) => Ok(dir),
        None => bail!(
            "{}: not a checkpoint (no state.json) nor a run folder with checkpoints",
            path.display()
        ),
    }
}

/// Loads the weights of a checkpoint onto `device`.
pub fn load_model(dir: &Path, device: &Device) -> Result<(DualPoseNet, TrainerState)> {
    let state = read_state(dir)?;
    let model = state
        .model
        .init(device)
        .context("building the network of the checkpoint")?
        .try_load_file(dir.join("model.bpk"))
        .map_err(|e| anyhow::anyhow!("loading {}: {e:?}", dir.join("model.bpk").display()))?;
    Ok((model, state))
}

/// The weights of a checkpoint on the autodiff version of `device`, for test-time refinement
/// (`None` when `refine` is false).
pub fn load_for_refinement(
    dir: &Path,
    device: &Device,
    refine: bool,
) -> Result<Option<(DualPoseNet, Device)>> {
    if !refine {
        return Ok(None);
    }
    let autodiff = device.clone().autodiff();
    Ok(Some((load_model(dir, &autodiff)?.0, autodiff)))
}

/// Loads the optimizer state of a checkpoint.
pub fn load_optimizer(dir: &Path) -> Result<FusedAdam> {
    let path = dir.join("optim.bin");
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    FusedAdam::from_bytes(&bytes).with_context(|| format!("decoding {}", path.display()))
}
