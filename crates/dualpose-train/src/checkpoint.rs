//! Checkpoints: `checkpoints/step-<N>/` holding `model.bpk` (burnpack, which keeps parameter
//! ids), `optim.bin` (the Adam moments, in one format for the host and the device Adam) and `state.json` (step, data order, the model
//! configuration and the checksum of each of the other two files). A checkpoint is written into
//! a temporary folder and renamed, so a folder named `step-<N>` is always complete; the
//! checksums are verified on every load, so a corrupted file is an error naming it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::Device;
use dualpose_data::loader::SamplerState;
use dualpose_geometry::datasets::Dataset;
use dualpose_model::loss::{Loss, LossKind};
use dualpose_model::optim::{Adam, FusedAdam};
use dualpose_model::{DualPoseNet, DualPoseNetConfig};
use serde::{Deserialize, Serialize};

use crate::error::{Context, Result, TrainError, fail};

/// The weights file of a checkpoint.
pub const MODEL_FILE: &str = "model.bpk";
/// The optimizer state file of a checkpoint.
pub const OPTIMIZER_FILE: &str = "optim.bin";
/// The state file of a checkpoint.
pub const STATE_FILE: &str = "state.json";

/// `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainerState {
    /// Steps completed.
    pub step: usize,
    /// Data order after those steps.
    pub sampler: SamplerState,
    /// The network configuration of the weights (read as any version saved it).
    #[serde(deserialize_with = "dualpose_model::config::deserialize_saved")]
    pub model: DualPoseNetConfig,
    /// XXH3-64 of `model.bpk` and `optim.bin` by file name (checkpoints written before checksums
    /// existed have none and load unverified).
    #[serde(default)]
    pub checksums: BTreeMap<String, String>,
}

/// The folder of the checkpoint at `step`.
pub(crate) fn step_dir(checkpoints: &Path, step: usize) -> PathBuf {
    checkpoints.join(format!("step-{step:08}"))
}

/// Complete checkpoints (folders `step-<N>` with a `state.json`), oldest first.
pub fn list(checkpoints: &Path) -> Result<Vec<(usize, PathBuf)>> {
    let mut found = Vec::new();
    let entries = match std::fs::read_dir(checkpoints) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(found),
        Err(e) => return Err(e).with_context(|| format!("listing {}", checkpoints.display())),
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(step) = name
            .strip_prefix("step-")
            .and_then(|s| s.parse::<usize>().ok())
            && entry.path().join(STATE_FILE).is_file()
        {
            found.push((step, entry.path()));
        }
    }
    found.sort();
    Ok(found)
}

/// Writes the checkpoint of `step` of any module: `model.bpk`, `optim.bin`, and the
/// `state.json` that `state` makes from their checksums; into a temporary folder renamed to
/// `step-<N>`, keeping only the newest `keep` checkpoints of `checkpoints`.
pub(crate) fn save_module<M: Module>(
    checkpoints: &Path,
    step: usize,
    model: &M,
    optimizer: &Adam,
    keep: usize,
    state: impl FnOnce(BTreeMap<String, String>) -> Result<String>,
) -> Result<PathBuf> {
    let target = step_dir(checkpoints, step);
    write_module(&target, model, optimizer, state)?;
    let all = list(checkpoints)?;
    if all.len() > keep {
        for (_, old) in &all[..all.len() - keep] {
            let _ = std::fs::remove_dir_all(old);
        }
    }
    Ok(target)
}

/// The folder of the best checkpoint (lowest validation loss) among `checkpoints`.
pub fn best_dir(checkpoints: &Path) -> PathBuf {
    checkpoints.join("best")
}

/// Writes a checkpoint of any module into the folder `target` (replacing it), through a
/// temporary folder beside it that is renamed, so `target` is always complete.
pub(crate) fn write_module<M: Module>(
    target: &Path,
    model: &M,
    optimizer: &Adam,
    state: impl FnOnce(BTreeMap<String, String>) -> Result<String>,
) -> Result<()> {
    let parent = target
        .parent()
        .ok_or_else(|| TrainError::invalid(format!("{}: no parent folder", target.display())))?;
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = target
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let temporary = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .tempdir_in(parent)
        .with_context(|| format!("creating a temporary folder in {}", parent.display()))?;
    let model_path = temporary.path().join(MODEL_FILE);
    model
        .clone()
        .save_file(model_path.clone())
        .map_err(|e| TrainError::invalid(format!("writing {}: {e}", model_path.display())))?;
    let optim_path = temporary.path().join(OPTIMIZER_FILE);
    std::fs::write(&optim_path, optimizer.to_bytes())
        .with_context(|| format!("writing {}", optim_path.display()))?;
    let mut checksums = BTreeMap::new();
    for (name, path) in [(MODEL_FILE, &model_path), (OPTIMIZER_FILE, &optim_path)] {
        let sum = dualpose_io::file_checksum(path)
            .with_context(|| format!("reading back {}", path.display()))?;
        checksums.insert(name.to_string(), sum);
    }
    let state_path = temporary.path().join(STATE_FILE);
    std::fs::write(&state_path, state(checksums)?)
        .with_context(|| format!("writing {}", state_path.display()))?;
    if target.exists() {
        std::fs::remove_dir_all(target)
            .with_context(|| format!("replacing {}", target.display()))?;
    }
    let written = temporary.keep();
    std::fs::rename(&written, target)
        .with_context(|| format!("renaming {} to {}", written.display(), target.display()))?;
    Ok(())
}

/// Reads `state.json` of a DualPoseNet checkpoint folder; another model's checkpoint is an
/// error naming its kind.
pub fn read_state(dir: &Path) -> Result<TrainerState> {
    // Read once: the kind is checked on the same parsed text the state comes from.
    dualposenet_state(dir, read_state_as(dir)?)
}

/// DualPoseNet's state from the parsed `state.json` of the checkpoint `dir`; another model's
/// is an error naming its kind.
pub(crate) fn dualposenet_state(dir: &Path, state: serde_json::Value) -> Result<TrainerState> {
    let kind = kind_of(&state);
    if kind != "dualposenet" {
        fail!(Incompatible[dir];
            "{} is a {kind} checkpoint, and this needs DualPoseNet's (VI-Net's rotation is evaluated with `dualpose eval --vinet RUN` on a DualPoseNet run)",
            dir.display()
        );
    }
    serde_json::from_value(state)
        .with_context(|| format!("parsing {}", dir.join(STATE_FILE).display()))
}

/// A stage's state from the parsed `state.json` of the checkpoint `dir`.
pub fn state_from<T: serde::de::DeserializeOwned>(
    dir: &Path,
    state: serde_json::Value,
) -> Result<T> {
    serde_json::from_value(state)
        .with_context(|| format!("parsing {}", dir.join(STATE_FILE).display()))
}

/// The model a checkpoint holds: the `kind` its `state.json` records (`"vinet"`), or
/// `"dualposenet"` for checkpoints without one (DualPoseNet's, which predate the field).
pub fn model_kind(dir: &Path) -> Result<String> {
    Ok(kind_of(&read_state_as(dir)?).to_string())
}

/// The `kind` of a parsed `state.json` ([`model_kind`]).
pub(crate) fn kind_of(state: &serde_json::Value) -> &str {
    state
        .get("kind")
        .and_then(|k| k.as_str())
        .unwrap_or("dualposenet")
}

/// The `config.toml` of the run folder the checkpoint `dir` belongs to, parsed, with its path;
/// `None` when the run folder has none (a checkpoint copied on its own).
pub(crate) fn run_config(dir: &Path) -> Result<Option<(PathBuf, toml::Table)>> {
    run_config_at(&run_folder(dir).join("config.toml"))
}

/// The classes of the dataset the run of the checkpoint or run folder `dir` trained on, as
/// `(class id, name)` ([`Dataset::labels`]): NOCS's categories, YCB-Video's objects or
/// LineMOD's, by the `kind` of the first `[[data.train]]` source of the run folder's
/// `config.toml` (NOCS's without one).
pub fn run_classes(dir: &Path) -> Result<Vec<(u8, String)>> {
    let config = if dir.join("config.toml").is_file() {
        dir.join("config.toml")
    } else {
        // A second stage's checkpoints sit in the run's `iterative/` (or `ts/`) folder.
        let stage = run_folder(dir);
        match stage.join("config.toml").is_file() {
            true => stage.join("config.toml"),
            false => stage.parent().unwrap_or(&stage).join("config.toml"),
        }
    };
    let Some((path, table)) = run_config_at(&config)? else {
        return Ok(Dataset::Nocs.labels());
    };
    let kind = table
        .get("data")
        .and_then(|d| d.get("train"))
        .and_then(|t| t.as_array())
        .and_then(|t| t.first())
        .and_then(|s| s.get("kind"))
        .and_then(|k| k.as_str())
        .unwrap_or("nocs");
    match kind.parse::<Dataset>() {
        Ok(dataset) => Ok(dataset.labels()),
        Err(_) => fail!(Config["data.train.kind"];
            "{}: data.train kind {kind:?} is not nocs, ycb or linemod",
            path.display()
        ),
    }
}

/// Reads `config.toml` at `path`, parsed; `None` when there is none.
fn run_config_at(path: &Path) -> Result<Option<(PathBuf, toml::Table)>> {
    if !path.is_file() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table = toml::from_str(&text)
        .map_err(|e| TrainError::invalid(format!("{}: {e}", path.display())))?;
    Ok(Some((path.to_path_buf(), table)))
}

/// Reads `state.json` of a checkpoint folder of any stage as `T`.
pub fn read_state_as<T: serde::de::DeserializeOwned>(dir: &Path) -> Result<T> {
    let path = dir.join(STATE_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading {} (is this a checkpoint folder?)", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Checks the file `name` of the checkpoint `dir` against `checksums` (a file without an entry
/// is not checked).
pub fn verify_file(dir: &Path, checksums: &BTreeMap<String, String>, name: &str) -> Result<()> {
    let Some(expected) = checksums.get(name) else {
        return Ok(());
    };
    let path = dir.join(name);
    let actual =
        dualpose_io::file_checksum(&path).with_context(|| format!("reading {}", path.display()))?;
    if &actual != expected {
        return Err(TrainError::Corrupted {
            message: format!(
                "{}: checksum {actual} differs from {expected} in {STATE_FILE}: the file is corrupted (use an earlier checkpoint)",
                path.display()
            ),
            path,
        });
    }
    Ok(())
}

/// The checkpoint folder of a path: the folder itself, a run folder (its newest checkpoint), or
/// a `model.bpk` inside a checkpoint.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if path.join(STATE_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    if path.file_name().is_some_and(|n| n == MODEL_FILE)
        && let Some(parent) = path.parent()
        && parent.join(STATE_FILE).is_file()
    {
        return Ok(parent.to_path_buf());
    }
    let not_one = || {
        format!(
            "{}: not a checkpoint (no state.json) nor a run folder with checkpoints",
            path.display()
        )
    };
    match list(&path.join("checkpoints"))?.pop() {
        Some((_, dir)) => Ok(dir),
        // A path that does not exist is not found, a folder without checkpoints is not one.
        None if !path.exists() => Err(TrainError::not_found(
            path,
            format!("{}: no such file or folder", not_one()),
        )),
        None => Err(TrainError::not_found(path.join("checkpoints"), not_one())),
    }
}

/// The run folder a checkpoint folder belongs to: the parent of its `checkpoints/` folder, or,
/// for a checkpoint kept elsewhere, the folder holding it.
pub fn run_folder(checkpoint: &Path) -> PathBuf {
    let parent = checkpoint.parent().filter(|p| !p.as_os_str().is_empty());
    match parent {
        Some(p) if p.file_name().is_some_and(|n| n == "checkpoints") => p
            .parent()
            .filter(|r| !r.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
        Some(p) => p.to_path_buf(),
        None => PathBuf::from("."),
    }
}

/// The loss the checkpoint `dir` was trained with: `optim.loss` and `optim.huber_delta` of the
/// resolved `config.toml` that training wrote into its run folder (the official Huber with delta
/// 1 where that file leaves them out), or `fallback` when the run folder has no `config.toml` (a
/// checkpoint copied out of its run).
///
/// The refinement of pose consistency uses the training loss, whatever configuration the
/// evaluation was given: a checkpoint trained with `l2` and evaluated with a Huber config
/// still refines with the L2 consistency loss its decoders were trained under.
pub fn training_loss(dir: &Path, fallback: Loss) -> Result<Loss> {
    let Some((path, table)) = run_config(dir)? else {
        return Ok(fallback);
    };
    let optim = table.get("optim");
    let kind: LossKind = match optim.and_then(|o| o.get("loss")) {
        None => LossKind::default(),
        Some(loss) => loss.clone().try_into().map_err(|e| {
            TrainError::config(
                "optim.loss",
                format!(
                    "{}: optim.loss = {loss}: {e} (expected \"huber\" or \"l2\")",
                    path.display()
                ),
            )
        })?,
    };
    let huber_delta = match optim.and_then(|o| o.get("huber_delta")) {
        None => Loss::OFFICIAL.huber_delta,
        Some(delta) => delta
            .as_float()
            .or_else(|| delta.as_integer().map(|i| i as f64))
            .filter(|d| *d > 0.0 && d.is_finite())
            .ok_or_else(|| {
                TrainError::config(
                    "optim.huber_delta",
                    format!(
                        "{}: optim.huber_delta = {delta} must be a positive number",
                        path.display()
                    ),
                )
            })?,
    };
    Ok(Loss { kind, huber_delta })
}

/// Loads the weights of a checkpoint onto `device`, after verifying them.
pub fn load_model(dir: &Path, device: &Device) -> Result<(DualPoseNet, TrainerState)> {
    let state = read_state(dir)?;
    let model = dualpose_model::init_for_loading(|| state.model.init(device))
        .context("building the network of the checkpoint")?;
    let model = load_weights(dir, &state.checksums, model)?;
    Ok((model, state))
}

/// `module` with the weights of the checkpoint `dir`'s `model.bpk`, after checking the file
/// against `checksums`.
pub fn load_weights<M: Module>(
    dir: &Path,
    checksums: &BTreeMap<String, String>,
    module: M,
) -> Result<M> {
    verify_file(dir, checksums, MODEL_FILE)?;
    let path = dir.join(MODEL_FILE);
    module
        .try_load_file(path.clone())
        .map_err(|e| TrainError::invalid(format!("loading {}: {e}", path.display())))
}

/// Reads `optim.bin` of the checkpoint `dir` after checking it against `checksums` (its
/// `state.json`'s, of either stage).
pub(crate) fn read_optimizer(
    dir: &Path,
    checksums: &BTreeMap<String, String>,
) -> Result<FusedAdam> {
    verify_file(dir, checksums, OPTIMIZER_FILE)?;
    let path = dir.join(OPTIMIZER_FILE);
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    FusedAdam::from_bytes(&bytes).with_context(|| format!("decoding {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_path_and_a_folder_without_checkpoints_are_not_found_with_their_paths() {
        let dir = tempfile::tempdir().expect("temp");
        let nowhere = dir.path().join("nowhere");
        let err = resolve(&nowhere).expect_err("missing");
        assert!(
            matches!(&err, TrainError::NotFound { path, message }
                if path == &nowhere && message.ends_with("no such file or folder")),
            "{err:?}"
        );
        let empty = dir.path().join("empty");
        std::fs::create_dir(&empty).expect("mkdir");
        let err = resolve(&empty).expect_err("no checkpoints");
        assert!(
            matches!(&err, TrainError::NotFound { path, message }
                if path == &empty.join("checkpoints") && message.contains("not a checkpoint")),
            "{err:?}"
        );
    }

    /// Writes a checkpoint atomically (with the checksums of its files in `state.json`) and keeps
    /// only the newest `keep`. `state.checksums` is filled in here.
    fn save(
        checkpoints: &Path,
        model: &DualPoseNet,
        optimizer: &Adam,
        state: &TrainerState,
        keep: usize,
    ) -> Result<PathBuf> {
        save_module(
            checkpoints,
            state.step,
            model,
            optimizer,
            keep,
            |checksums| {
                let mut state = state.clone();
                state.checksums = checksums;
                Ok(serde_json::to_string_pretty(&state)?)
            },
        )
    }

    /// Loads the optimizer state of a checkpoint, after verifying it. The state is the same whichever
    /// Adam and backend wrote it ([`Adam::from_host`] places it).
    fn load_optimizer(dir: &Path) -> Result<FusedAdam> {
        read_optimizer(dir, &read_state(dir)?.checksums)
    }

    fn saved(dir: &Path) -> (DualPoseNet, PathBuf) {
        let device = Device::flex();
        device.seed(3);
        let config = DualPoseNetConfig::small();
        let model = config.init(&device).unwrap();
        let state = TrainerState {
            step: 7,
            sampler: SamplerState {
                seed: 0,
                epoch: 0,
                position: 0,
            },
            model: config,
            checksums: BTreeMap::new(),
        };
        let path = save(
            &dir.join("checkpoints"),
            &model,
            &Adam::Host(FusedAdam::default()),
            &state,
            2,
        )
        .unwrap();
        (model, path)
    }

    #[test]
    fn the_training_loss_comes_from_the_run_folder() {
        let dir = tempfile::tempdir().unwrap();
        let checkpoint = dir.path().join("checkpoints").join("step-00000007");
        std::fs::create_dir_all(&checkpoint).unwrap();
        // No config.toml: the fallback (the configuration the caller was given).
        assert_eq!(training_loss(&checkpoint, Loss::l2()).unwrap(), Loss::l2());
        let config = dir.path().join("config.toml");
        std::fs::write(&config, "[optim]\nlr = 0.001\nloss = \"l2\"\n").unwrap();
        assert_eq!(
            training_loss(&checkpoint, Loss::OFFICIAL).unwrap(),
            Loss::l2()
        );
        // A config.toml without optim.loss was trained with the default.
        std::fs::write(&config, "[optim]\nlr = 0.001\n").unwrap();
        assert_eq!(
            training_loss(&checkpoint, Loss::l2()).unwrap(),
            Loss::OFFICIAL
        );
        std::fs::write(&config, "[optim]\nhuber_delta = 0.01\n").unwrap();
        assert_eq!(
            training_loss(&checkpoint, Loss::l2()).unwrap(),
            Loss::huber(0.01)
        );
        for (text, key) in [
            ("[optim]\nloss = \"l1\"\n", "optim.loss"),
            ("[optim]\nhuber_delta = -1.0\n", "optim.huber_delta = -1"),
            (
                "[optim]\nhuber_delta = \"small\"\n",
                "optim.huber_delta = \"small\"",
            ),
        ] {
            std::fs::write(&config, text).unwrap();
            let err = training_loss(&checkpoint, Loss::OFFICIAL)
                .unwrap_err()
                .to_string();
            assert!(err.contains("config.toml") && err.contains(key), "{err}");
        }
    }

    #[test]
    fn one_flipped_byte_in_either_file_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let (model, path) = saved(dir.path());
        let state = read_state(&path).unwrap();
        assert_eq!(state.checksums.len(), 2);
        let (loaded, _) = load_model(&path, &Device::flex()).unwrap();
        assert_eq!(loaded.num_params(), model.num_params());
        load_optimizer(&path).unwrap();
        assert!(
            !std::fs::read_dir(dir.path().join("checkpoints"))
                .unwrap()
                .any(|e| e.unwrap().file_name().to_string_lossy().starts_with('.')),
            "no temporary folder left"
        );

        for name in [MODEL_FILE, OPTIMIZER_FILE] {
            let file = path.join(name);
            let original = std::fs::read(&file).unwrap();
            let mut bytes = original.clone();
            // Past any header: inside the tensor data or the moments.
            let at = bytes.len() * 3 / 4;
            bytes[at] ^= 0x01;
            std::fs::write(&file, &bytes).unwrap();
            let err = if name == MODEL_FILE {
                load_model(&path, &Device::flex()).map(|_| ()).unwrap_err()
            } else {
                load_optimizer(&path).map(|_| ()).unwrap_err()
            }
            .to_string();
            assert!(err.contains(name) && err.contains("corrupted"), "{err}");
            std::fs::write(&file, &original).unwrap();
        }
    }

    /// Every truncation of a checkpoint's `state.json`, and arbitrary bytes in its place, is
    /// refused by `read_state` and `load_model` with an error naming the file; never a panic.
    #[test]
    fn a_damaged_state_json_is_refused_naming_it() {
        use proptest::prelude::*;
        let dir = tempfile::tempdir().unwrap();
        let (_, path) = saved(dir.path());
        let state = path.join(STATE_FILE);
        let original = std::fs::read(&state).unwrap();
        let check = |bytes: &[u8]| -> Result<(), String> {
            std::fs::write(&state, bytes).map_err(|e| e.to_string())?;
            let name = state.display().to_string();
            match read_state(&path) {
                Ok(_) => Ok(()),
                Err(e) if e.to_string().contains(&name) => Ok(()),
                Err(e) => Err(format!("read_state: {e}")),
            }?;
            match load_model(&path, &Device::flex()) {
                Ok(_) => Ok(()),
                Err(e) if e.to_string().contains(&path.display().to_string()) => Ok(()),
                Err(e) => Err(format!("load_model: {e}")),
            }
        };
        for cut in 0..original.len() {
            check(&original[..cut]).unwrap_or_else(|m| panic!("cut at {cut}: {m}"));
        }
        let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig::with_cases(64));
        runner
            .run(&proptest::collection::vec(any::<u8>(), 0..400), |bytes| {
                prop_assert!(check(&bytes).is_ok());
                Ok(())
            })
            .unwrap();
        std::fs::write(&state, &original).unwrap();
        assert!(load_model(&path, &Device::flex()).is_ok());
    }

    #[test]
    fn run_folders_and_paths_resolve() {
        let dir = tempfile::tempdir().unwrap();
        let (_, path) = saved(dir.path());
        assert_eq!(resolve(dir.path()).unwrap(), path);
        assert_eq!(resolve(&path.join(MODEL_FILE)).unwrap(), path);
        assert_eq!(run_folder(&path), dir.path());
        // A checkpoint kept outside a run: its own parent; a bare relative name: here.
        assert_eq!(run_folder(Path::new("/x/ckpt")), Path::new("/x"));
        assert_eq!(run_folder(Path::new("ckpt")), Path::new("."));
        assert_eq!(
            run_folder(Path::new("checkpoints/step-00000004")),
            Path::new(".")
        );
        let err = resolve(&dir.path().join("nothing"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a checkpoint"), "{err}");
    }
}
