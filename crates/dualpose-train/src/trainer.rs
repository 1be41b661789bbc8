//! A training run of a configuration: its stages (DualPoseNet, then the second stage when
//! `[iterative]` is enabled; VI-Net's rotation network, then its translation-and-size network
//! when `[vinet.ts]` is enabled) chained in one run folder, locked for the whole run, through the
//! one loop of [`crate::run`].

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::tensor::Device;
use dualpose_data::loader::TrainingSet;
use serde::{Deserialize, Serialize};

use crate::batch::CacheDataset;
use crate::checkpoint;
use crate::config::{Config, ModelConfig};
use crate::error::{Context, Result, TrainError, fail};
use crate::iterative::stage::IterativeStage;
use crate::log::{LogLine, read_log};
use crate::pose_stage::PoseStage;
use crate::prepare::prepare_all;
use crate::progress::Progress;
use crate::run::{Run, RunFolder, RunSettings, StageSummary, TrainOptions};
use crate::vinet::VINetStage;
use crate::vinet::batch::SyntheticRecords;
use crate::vinet::ts::TsStage;

/// What a finished run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// Steps of the first stage.
    pub steps: usize,
    /// The first stage's newest checkpoint (`None` when nothing had to be done and none
    /// existed).
    pub checkpoint: Option<PathBuf>,
    /// The first stage's logged lines, the resumed history included.
    pub log: Vec<LogLine>,
    /// Every later stage trained after the first, in order, by its folder in the run
    /// (`iterative` with `[iterative]` enabled, `ts` for VI-Net with `[vinet.ts]` enabled).
    pub later: Vec<(String, StageSummary)>,
}

impl TrainSummary {
    /// The lines `dualpose train` prints when it ends: the first stage's steps and checkpoint
    /// (left out when only the second stage was asked for), then each later stage's.
    pub fn describe(&self, config: &Config, second_stage_only: bool) -> String {
        let mut lines = Vec::new();
        match &self.checkpoint {
            Some(_) if second_stage_only => {}
            Some(dir) => lines.push(format!(
                "done: {} steps; checkpoint {}",
                self.steps,
                dir.display()
            )),
            None => lines.push(format!(
                "nothing to do: the run already has {} of {} steps",
                self.steps,
                config.first_stage_steps()
            )),
        }
        for (folder, stage) in &self.later {
            lines.push(match &stage.checkpoint {
                Some(dir) => format!(
                    "{folder} stage done: {} steps; checkpoint {}",
                    stage.steps,
                    dir.display()
                ),
                None => format!("{folder} stage: nothing to do at step {}", stage.steps),
            });
        }
        lines.join("\n")
    }

    /// The later stage in `folder` (`"iterative"`, `"ts"`), when the run trained one.
    pub fn stage(&self, folder: &str) -> Option<&StageSummary> {
        self.later
            .iter()
            .find(|(f, _)| f == folder)
            .map(|(_, summary)| summary)
    }
}

/// Trains `config` in `run_dir` on `devices` (plain devices; their autodiff versions are used).
/// One device trains alone; several train the first stage data-parallel (see
/// `parallel`), the first holding the network, the optimiser and the data; a device
/// may repeat.
///
/// With `[iterative]` enabled the first stage stops at `iterative.start` and the second stage
/// trains on the first device from there to `optim.max_steps`. With
/// [`TrainOptions::second_stage_only`] only the second stage trains, on the run folder's
/// newest first-stage checkpoint (see `second_stage_config`).
pub fn train(
    config: &Config,
    run_dir: &Path,
    devices: &[Device],
    options: TrainOptions,
    progress: &dyn Progress,
) -> Result<TrainSummary> {
    let device = devices
        .first()
        .ok_or_else(|| TrainError::invalid("training needs at least one device"))?;
    let settings = RunSettings::of(config);
    settings.check_devices(devices.len())?;
    let mut config = match options.second_stage_only {
        true => second_stage_config(config, run_dir)?,
        false => with_early_start(config.clone(), run_dir)?,
    };
    let folder = RunFolder::lock(run_dir)?;
    let mut stages = Vec::new();
    if !options.second_stage_only {
        stages.push(crate::pose_stage::FOLDER);
    }
    if config.iterative.enabled {
        stages.push(crate::iterative::FOLDER);
    }
    let vinet_ts = matches!(config.model, ModelConfig::VINet(_)) && config.vinet.ts.enabled;
    if vinet_ts {
        stages.push(crate::vinet::ts::FOLDER);
    }
    for stage in stages {
        folder.resume_point(stage, options.resume)?;
    }
    let resolved = run_dir.join("config.toml");
    dualpose_io::write_atomically(&resolved, config.resolved_toml()?.as_bytes())
        .with_context(|| format!("writing {}", resolved.display()))?;
    let (set, val_set) = open_caches(&config, progress)?;
    let synthetic = SyntheticRecords::of(&config, &set.source_ranges());
    let run = Run::new(folder, set, devices, settings, options)?;
    if let ModelConfig::VINet(_) = &config.model {
        let stage = VINetStage::new(&config, device, val_set.clone(), synthetic.clone())?;
        let first = run.train(&stage, progress)?;
        let mut later = Vec::new();
        if vinet_ts {
            let stage = TsStage::new(&config, device, val_set, synthetic)?;
            let ts = run.train(&stage, progress)?;
            later.push((crate::vinet::ts::FOLDER.to_string(), ts));
        }
        return Ok(TrainSummary {
            steps: first.steps,
            checkpoint: first.checkpoint,
            log: first.log,
            later,
        });
    }
    let first = match options.second_stage_only {
        true => finished_first_stage(run_dir, config.iterative.start)?,
        false => run.train(&PoseStage::new(&config, device, val_set.clone())?, progress)?,
    };
    if config.iterative.enabled && first.steps < config.iterative.start {
        record_early_start(run_dir, first.steps)?;
        config.iterative.start = first.steps;
    }
    let mut later = Vec::new();
    if config.iterative.enabled {
        let stage = IterativeStage::new(&config, run_dir, device, val_set)?;
        let second = run.train(&stage, progress)?;
        later.push((crate::iterative::FOLDER.to_string(), second));
    }
    Ok(TrainSummary {
        steps: first.steps,
        checkpoint: first.checkpoint,
        log: first.log,
        later,
    })
}

/// The configuration of a second stage trained alone on the run folder `run_dir`:
/// `iterative.start` becomes the step of its newest first-stage checkpoint, and
/// `optim.max_steps` that step plus the second-stage steps the configuration plans
/// (`optim.max_steps - iterative.start`). `[iterative]` must be enabled.
pub fn second_stage_config(config: &Config, run_dir: &Path) -> Result<Config> {
    if !config.iterative.enabled {
        fail!(Config["iterative.enabled"];
            "training only the second stage needs [iterative] enabled = true in the configuration (with its start and optim.max_steps, whose difference is the second stage's length)"
        );
    }
    let Some((step, _)) = checkpoint::list(&run_dir.join("checkpoints"))?.pop() else {
        fail!(NotFound[run_dir.join("checkpoints")];
            "{} has no first-stage checkpoint to train a second stage on",
            run_dir.display()
        );
    };
    let planned = config.optim.max_steps - config.iterative.start;
    let mut config = config.clone();
    config.iterative.start = step;
    config.optim.max_steps = step + planned;
    Ok(config)
}

/// The file in the second stage's folder that records where the first stage ended early
/// (`iterative.start_margin`).
const EARLY_START_FILE: &str = "start.json";

/// Where the second stage took over, when the first stage ended early.
#[derive(Debug, Serialize, Deserialize)]
struct EarlyStart {
    /// The first stage's last step.
    step: usize,
}

/// `config` with `iterative.start` at the step where the run's first stage ended early, if it
/// did (a resumed run continues with the second stage).
fn with_early_start(mut config: Config, run_dir: &Path) -> Result<Config> {
    let path = crate::iterative::stage_dir(run_dir).join(EARLY_START_FILE);
    if config.iterative.enabled && path.is_file() {
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let early: EarlyStart = serde_json::from_str(&text)
            .with_context(|| format!("{}: not an early-start record", path.display()))?;
        config.iterative.start = early.step.min(config.iterative.start);
    }
    Ok(config)
}

/// Records that the first stage ended at `step` (atomically).
fn record_early_start(run_dir: &Path, step: usize) -> Result<()> {
    let dir = crate::iterative::stage_dir(run_dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(EARLY_START_FILE);
    let text = serde_json::to_string_pretty(&EarlyStart { step })?;
    dualpose_io::write_atomically(&path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// The summary of a first stage that is not trained in this call: its checkpoint of `step` and
/// its log.
fn finished_first_stage(run_dir: &Path, step: usize) -> Result<StageSummary> {
    Ok(StageSummary {
        steps: step,
        checkpoint: Some(checkpoint::step_dir(&run_dir.join("checkpoints"), step)),
        log: read_log(&run_dir.join("log.jsonl"), step)?,
    })
}

/// Opens the training caches (checking them against the network) and the validation cache.
fn open_caches(
    config: &Config,
    progress: &dyn Progress,
) -> Result<(Arc<TrainingSet>, Option<CacheDataset>)> {
    let caches = prepare_all(config, &config.data.cache_dir, progress)?;
    let set = Arc::new(TrainingSet::open(&caches.train)?);
    let (grid, n_points) = config.cache_shape();
    if (set.grid(), set.n_points()) != (grid, n_points) {
        fail!(Incompatible[&config.data.cache_dir];
            "the caches hold {} x {} maps with {} points but the model wants grid {grid} and {n_points} points; run `dualpose prepare` again",
            set.grid(),
            set.grid(),
            set.n_points(),
        );
    }
    let val_set = caches
        .val
        .as_ref()
        .map(|d| TrainingSet::open(std::slice::from_ref(d)))
        .transpose()?
        .filter(|s| !s.is_empty())
        .map(|s| CacheDataset::new(Arc::new(s)));
    Ok((set, val_set))
}
