//! The one training loop. A [`Run`] holds a locked run folder (for the whole run, across its
//! stages), the training records and the loop's settings; [`Run::train`] trains one [`Stage`]
//! in it: resume point, optimiser, loader, steps, log, validation, checkpoints with the
//! finiteness check, plots and the stop rules are the same for every stage.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::data::dataset::Dataset;
use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor};
use dualpose_data::loader::{Augment, EpochSampler, Loader, SamplerState, TrainingSet};
use dualpose_io::FolderLock;
use dualpose_model::optim::Adam;

use crate::batch::CacheDataset;
use crate::checkpoint;
use crate::config::Config;
use crate::error::{Context, Result, TrainError, fail};
use crate::log::{LogLine, Terms, TrainLog, plot_log};
use crate::parallel::{StepValues, gradients};
use crate::progress::{Progress, Task};
use crate::stage::{CheckpointHeader, Fresh, MakeBatch, Stage, StageBatch, StageFacts};

/// How a run starts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TrainOptions {
    /// Continue from the newest checkpoint of each stage (a stage folder with checkpoints is
    /// refused without it).
    pub resume: bool,
    /// Train only the second stage, on the newest first-stage checkpoint of the run folder
    /// (`dualpose train --second-stage`).
    pub second_stage_only: bool,
    /// Testing aid, not part of the documented face: make the loss of this (1-based) step NaN
    /// (the NaN-stop tests of `tests/trainer.rs`).
    #[doc(hidden)]
    pub inject_nan_at: Option<usize>,
}

/// The loop's settings, the same for every stage of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSettings {
    /// Instances per step (the global batch over all devices).
    pub batch_size: usize,
    /// Training augmentation.
    pub augment: Augment,
    /// Log every this many steps.
    pub log_every: usize,
    /// Checkpoint every this many steps.
    pub checkpoint_every: usize,
    /// Checkpoints kept per stage.
    pub keep: usize,
    /// Keep the checkpoint of the lowest validation loss in `checkpoints/best/`.
    pub keep_best: bool,
    /// Validate every this many steps (0: never).
    pub eval_every: usize,
    /// Plot the losses at the end of each stage.
    pub plots: bool,
    /// Each training source's share of an epoch (`data.shares`; empty: every record once).
    pub shares: Vec<f64>,
}

impl RunSettings {
    /// The settings of `config`.
    pub fn of(config: &Config) -> Self {
        Self {
            batch_size: config.data.batch_size,
            augment: config.data.augment,
            log_every: config.log.every,
            checkpoint_every: config.checkpoint.every,
            keep: config.checkpoint.keep,
            keep_best: config.checkpoint.keep_best,
            eval_every: config.eval.every,
            plots: config.log.plots,
            shares: config.data.shares.clone(),
        }
    }

    /// Checks that the batch splits evenly over `devices` (at least one).
    pub fn check_devices(&self, devices: usize) -> Result<()> {
        if devices == 0 {
            fail!("training needs at least one device");
        }
        if !crate::config::splits_evenly(self.batch_size, devices) {
            fail!(Config["data.batch_size"];
                "data.batch_size = {} does not split evenly over {devices} devices",
                self.batch_size
            );
        }
        Ok(())
    }
}

/// What one stage's training did.
#[derive(Debug, Clone, PartialEq)]
pub struct StageSummary {
    /// Steps completed, counted over the whole run.
    pub steps: usize,
    /// The stage's newest checkpoint (`None` when nothing had to be done and none existed).
    pub checkpoint: Option<PathBuf>,
    /// The stage's logged lines, the resumed history included.
    pub log: Vec<LogLine>,
}

/// A locked run folder: a second trainer on it is refused until this is dropped.
#[derive(Debug)]
pub struct RunFolder {
    dir: PathBuf,
    _lock: FolderLock,
}

impl RunFolder {
    /// Locks `dir` (creating it), or says which process holds it.
    pub fn lock(dir: &Path) -> Result<Self> {
        let lock = FolderLock::acquire(dir).map_err(|e| TrainError::RunFolderInUse {
            dir: dir.to_path_buf(),
            pid: match &e {
                dualpose_io::LockError::Held { pid, .. } => *pid,
                _ => None,
            },
            message: format!(
                "{e}: another `dualpose train` is writing this run folder (wait for it, or choose another --out)"
            ),
        })?;
        Ok(Self {
            dir: dir.to_path_buf(),
            _lock: lock,
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The newest checkpoint of the stage folder `folder` to resume from; a stage folder with
    /// checkpoints is refused without `resume`, so that nothing is overwritten.
    pub(crate) fn resume_point(&self, folder: &str, resume: bool) -> Result<Option<PathBuf>> {
        let stage = stage_dir(&self.dir, folder);
        let existing = checkpoint::list(&stage.join("checkpoints"))?;
        match (existing.last(), resume) {
            (Some(_), false) => Err(TrainError::WouldOverwrite {
                message: format!(
                    "{} already has checkpoints; pass --resume to continue it or --out for a new run",
                    stage.display()
                ),
                dir: stage,
            }),
            (Some((_, dir)), true) => Ok(Some(dir.clone())),
            (None, _) => Ok(None),
        }
    }
}

/// The folder of the stage folder `folder` inside the run folder `run` (`""`: the run folder).
fn stage_dir(run: &Path, folder: &str) -> PathBuf {
    if folder.is_empty() {
        run.to_path_buf()
    } else {
        run.join(folder)
    }
}

/// A training run: its locked folder, the training records, the devices and the loop's
/// settings. Stages train in it one after the other with [`Run::train`].
pub struct Run {
    folder: RunFolder,
    set: Arc<TrainingSet>,
    devices: Vec<Device>,
    settings: RunSettings,
    options: TrainOptions,
}

impl Run {
    /// A run in `folder` over the records of `set` on `devices` (plain devices; several train
    /// data-parallel stages data-parallel, the first holding the module and the optimiser).
    pub fn new(
        folder: RunFolder,
        set: Arc<TrainingSet>,
        devices: &[Device],
        settings: RunSettings,
        options: TrainOptions,
    ) -> Result<Self> {
        settings.check_devices(devices.len())?;
        Ok(Self {
            folder,
            set,
            devices: devices.to_vec(),
            settings,
            options,
        })
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        self.folder.dir()
    }

    /// Trains `stage` from its newest checkpoint (with `resume`) or from its fresh start to its
    /// last step, then plots its losses.
    pub fn train<S: Stage>(&self, stage: &S, progress: &dyn Progress) -> Result<StageSummary> {
        StageLoop::start(self, stage, progress)?.run(progress)
    }
}

/// One stage being trained.
struct StageLoop<'r, S: Stage> {
    run: &'r Run,
    stage: &'r S,
    facts: StageFacts,
    dir: PathBuf,
    /// Always `Some` between steps (the optimizer takes the module by value).
    module: Option<S::Module>,
    optimizer: Adam,
    step: usize,
    sampler: SamplerState,
    loader: Loader<S::Batch>,
    /// The autodiff devices of the data-parallel replicas (empty: one device, no replicas).
    replicas: Vec<Device>,
    log: TrainLog,
    last_good: Option<PathBuf>,
    /// The lowest validation loss so far (of the resumed log too).
    best: Option<f64>,
    window: (Instant, usize),
}

impl<'r, S: Stage> StageLoop<'r, S> {
    /// The stage's module, optimiser, step, data order, log and loader, resumed or fresh.
    fn start(run: &'r Run, stage: &'r S, progress: &dyn Progress) -> Result<Self> {
        let facts = stage.facts();
        let dir = stage_dir(run.dir(), &facts.folder);
        let resume_from = run.folder.resume_point(&facts.folder, run.options.resume)?;
        if resume_from.is_none() && run.options.resume {
            progress.note(&format!(
                "{}: no checkpoint in {}; starting from scratch",
                facts.label,
                dir.join("checkpoints").display()
            ));
        }
        let autodiff = stage.device().clone().autodiff();
        let (settings, placement) = (facts.adam, facts.placement);
        let (module, optimizer, step, sampler) = match &resume_from {
            Some(checkpoint_dir) => {
                // state.json read once: the header and the stage's own check come from it.
                let state: serde_json::Value = checkpoint::read_state_as(checkpoint_dir)?;
                let header: CheckpointHeader =
                    checkpoint::state_from(checkpoint_dir, state.clone())?;
                let module = stage.module_for(checkpoint_dir, state)?;
                let module = checkpoint::load_weights(checkpoint_dir, &header.checksums, module)?;
                let host = checkpoint::read_optimizer(checkpoint_dir, &header.checksums)?
                    .with_form(settings.form);
                progress.note(&format!(
                    "{}: resuming from {} (step {})",
                    facts.label,
                    checkpoint_dir.display(),
                    header.step
                ));
                let optimizer = Adam::from_host(host, placement, &autodiff);
                (module, optimizer, header.step, header.sampler)
            }
            None => {
                let Fresh {
                    module,
                    step,
                    sampler,
                } = stage.fresh()?;
                (
                    module,
                    Adam::new(settings, placement, &autodiff),
                    step,
                    sampler,
                )
            }
        };
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let log = TrainLog::open(&dir.join("log.jsonl"), step, resume_from.is_some())?;
        let best = lowest_validation_loss(log.lines());
        let replicas = match run.devices.len() {
            n if n > 1 && facts.data_parallel => {
                run.devices.iter().map(|d| d.clone().autodiff()).collect()
            }
            _ => Vec::new(),
        };
        Ok(Self {
            loader: start_loader(run, sampler, stage.batcher())?,
            run,
            stage,
            facts,
            dir,
            module: Some(module),
            optimizer,
            step,
            sampler,
            replicas,
            log,
            best,
            last_good: resume_from,
            window: (Instant::now(), 0),
        })
    }

    /// The module being trained.
    fn module(&self) -> Result<&S::Module> {
        self.module
            .as_ref()
            .ok_or_else(|| TrainError::invalid("the module was lost in a failed optimizer step"))
    }

    /// Trains to the stage's last step, then plots the losses.
    fn run(mut self, progress: &dyn Progress) -> Result<StageSummary> {
        let (first, total) = (self.step, self.facts.last_step);
        self.note_start(progress)?;
        let task = progress.task(&self.facts.label, "steps");
        let settings = self.run.settings.clone();
        while self.step < total {
            let (values, lr) = self.train_step()?;
            let val_loss = self.validate_if_due()?;
            let mut stop = None;
            if let Some(loss) = val_loss {
                self.keep_if_best(loss)?;
                stop = self.stage.stop_early(self.module()?)?;
            }
            if self.step.is_multiple_of(settings.log_every)
                || self.step == total
                || val_loss.is_some()
            {
                self.log_step(values, lr, val_loss, task.as_ref(), first)?;
            }
            if self.step.is_multiple_of(settings.checkpoint_every)
                || self.step == total
                || stop.is_some()
            {
                self.save_checkpoint()?;
            }
            if let Some(why) = stop {
                progress.note(&format!("{why} (step {})", self.step));
                break;
            }
        }
        drop(task);
        if settings.plots && !self.log.lines().is_empty() {
            let plots = self.dir.join("plots");
            std::fs::create_dir_all(&plots)
                .with_context(|| format!("creating {}", plots.display()))?;
            plot_log(self.log.lines(), &plots.join("loss.png"))?;
        }
        Ok(StageSummary {
            steps: self.step,
            checkpoint: self.last_good.clone(),
            log: self.log.lines().to_vec(),
        })
    }

    /// The note at the start: what trains, on what, where.
    fn note_start(&self, progress: &dyn Progress) -> Result<()> {
        let extra = self.stage.describe();
        progress.note(&format!(
            "{}: training {} parameters on {} instances, steps {}..{}, batch {} on {} device(s), {} Adam{}{extra}; folder {}",
            self.facts.label,
            self.module()?.num_params(),
            self.run.set.len(),
            self.step,
            self.facts.last_step,
            self.run.settings.batch_size,
            self.replicas.len().max(1),
            self.optimizer.kind(),
            if extra.is_empty() { "" } else { ", " },
            self.dir.display()
        ));
        Ok(())
    }

    /// One optimisation step on the next batch; a non-finite loss stops the run.
    fn train_step(&mut self) -> Result<(StepValues, f64)> {
        let (loaded, state_after) = self
            .loader
            .next_batch()
            .ok_or_else(|| TrainError::invalid("the data loader stopped"))?;
        let batch = loaded?;
        let main = self.stage.device();
        let (mut values, grads) = gradients(
            self.stage,
            &self.facts,
            self.module()?,
            &batch,
            &self.replicas,
            main,
        )?;
        if self.run.options.inject_nan_at == Some(self.step + 1) {
            values.value = f64::NAN;
        }
        if !values.is_finite() {
            self.fail_non_finite(&values, batch.indices())?;
        }
        let lr = self.facts.schedule.at(self.step - self.facts.first_step);
        drop(batch);
        let module = self
            .module
            .take()
            .ok_or_else(|| TrainError::invalid("the module is missing"))?;
        self.module = Some(self.optimizer.step(lr, module, grads)?);
        self.step += 1;
        self.sampler = state_after;
        self.window.1 += self.run.settings.batch_size;
        Ok((values, lr))
    }

    /// The error of a non-finite loss, naming the step, the batch and where to continue.
    fn fail_non_finite(&self, values: &StepValues, indices: &[usize]) -> Result<()> {
        let shown: Vec<String> = indices.iter().take(8).map(|i| i.to_string()).collect();
        let more = if indices.len() > 8 { ", ..." } else { "" };
        let what = if self.facts.folder.is_empty() {
            "the loss".to_string()
        } else {
            format!("the {} loss", self.facts.label)
        };
        let shown_value = if values.value.is_finite() {
            format!("{:?}", values.terms)
        } else {
            values.value.to_string()
        };
        Err(TrainError::NonFinite {
            step: self.step + 1,
            last_good: self.last_good.clone(),
            message: format!(
                "{what} became {shown_value} at step {} (batch of cache records {}{more}); training stopped without saving. {}; lower {} or check the data",
                self.step + 1,
                shown.join(", "),
                self.last_good_sentence(),
                self.facts.lr_key
            ),
        })
    }

    /// The validation loss when validation is due at this step.
    fn validate_if_due(&self) -> Result<Option<f64>> {
        let every = self.run.settings.eval_every;
        if every > 0 && self.step.is_multiple_of(every) {
            self.stage.validate(self.module()?)
        } else {
            Ok(None)
        }
    }

    /// Appends a log line and updates the progress message (the task counts the steps of this
    /// call, from `first`).
    fn log_step(
        &mut self,
        values: StepValues,
        lr: f64,
        val_loss: Option<f64>,
        task: &dyn Task,
        first: usize,
    ) -> Result<()> {
        let seconds = self.window.0.elapsed().as_secs_f64();
        let line = LogLine {
            step: self.step,
            loss: values.value,
            terms: Terms::new(&self.facts.terms, &values.terms),
            lr,
            samples_per_s: self.window.1 as f64 / seconds.max(1e-9),
            val_loss,
        };
        let terms: Vec<String> = line
            .terms
            .0
            .iter()
            .map(|(name, v)| format!("{name} {v:.4}"))
            .collect();
        let total = self.facts.last_step;
        task.update(
            self.step - first,
            total - first,
            &format!(
                "step {}/{total}, loss {:.4} ({}), lr {lr:.2e}, {:.1} samples/s{}",
                self.step,
                line.loss,
                terms.join(", "),
                line.samples_per_s,
                val_loss.map_or(String::new(), |v| format!(", val {v:.4}"))
            ),
        );
        self.log.push(line)?;
        self.window = (Instant::now(), 0);
        Ok(())
    }

    /// Writes a checkpoint, after checking that every parameter is finite.
    fn save_checkpoint(&mut self) -> Result<()> {
        let module = self.module()?;
        if let Some(bad) = first_non_finite_parameter(module) {
            return Err(TrainError::NonFinite {
                step: self.step,
                last_good: self.last_good.clone(),
                message: format!(
                    "a {} parameter of {bad} is not finite at step {}; training stopped without saving. {}",
                    self.facts.label,
                    self.step,
                    self.last_good_sentence()
                ),
            });
        }
        let saved = checkpoint::save_module(
            &self.dir.join("checkpoints"),
            self.step,
            module,
            &self.optimizer,
            self.run.settings.keep,
            |checksums| self.state_json(checksums),
        )?;
        self.last_good = Some(saved);
        Ok(())
    }

    /// Writes `checkpoints/best/` when `val_loss` is the lowest so far (and keeping it is on).
    fn keep_if_best(&mut self, val_loss: f64) -> Result<()> {
        let improved = val_loss.is_finite() && self.best.is_none_or(|b| val_loss < b);
        if !self.run.settings.keep_best || !improved {
            return Ok(());
        }
        let module = self.module()?;
        if first_non_finite_parameter(module).is_some() {
            return Ok(());
        }
        let target = checkpoint::best_dir(&self.dir.join("checkpoints"));
        checkpoint::write_module(&target, module, &self.optimizer, |checksums| {
            self.state_json(checksums)
        })?;
        self.best = Some(val_loss);
        Ok(())
    }

    /// The `state.json` of a checkpoint of the current step with the files' `checksums`.
    fn state_json(&self, checksums: std::collections::BTreeMap<String, String>) -> Result<String> {
        self.stage.state_json(CheckpointHeader {
            step: self.step,
            sampler: self.sampler,
            checksums,
        })
    }

    /// Where to continue from, for the stop messages.
    fn last_good_sentence(&self) -> String {
        match &self.last_good {
            Some(dir) => format!(
                "The last good checkpoint is {}; continue from it with --resume",
                dir.display()
            ),
            None => "No checkpoint was written yet, so a new run starts from step 0".to_string(),
        }
    }
}

/// The lowest finite validation loss of a log.
fn lowest_validation_loss(lines: &[LogLine]) -> Option<f64> {
    lines
        .iter()
        .filter_map(|l| l.val_loss)
        .filter(|v| v.is_finite())
        .min_by(f64::total_cmp)
}

/// The prefetching loader over the run's records from `sampler`, batches made by `batcher`.
fn start_loader<B: StageBatch>(
    run: &Run,
    sampler: SamplerState,
    batcher: MakeBatch<B>,
) -> Result<Loader<B>> {
    let batch = run.settings.batch_size;
    let sampler = match run.settings.shares.is_empty() {
        true => EpochSampler::new(run.set.len(), batch, sampler),
        false => EpochSampler::mixed(
            &run.set.source_ranges(),
            &run.settings.shares,
            batch,
            sampler,
        ),
    };
    let sampler = sampler.map_err(|e| {
        TrainError::invalid(format!(
            "{e} (data.batch_size = {batch}; the caches hold {} instances)",
            run.set.len()
        ))
    })?;
    let dataset = CacheDataset::new(run.set.clone());
    Ok(Loader::start(
        move |index| dataset.get(index),
        batcher,
        sampler,
        run.settings.augment,
        4,
    ))
}

/// The first parameter tensor (by its shape) holding a NaN or an infinity, if any.
pub(crate) fn first_non_finite_parameter<M: Module>(model: &M) -> Option<String> {
    struct Check(Option<String>);
    impl ModuleVisitor for Check {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if self.0.is_some() {
                return;
            }
            let value = param.val();
            let shape = value.dims();
            let finite = value
                .into_data()
                .try_to_vec::<f32>()
                .map(|v| v.iter().all(|x| x.is_finite()))
                .unwrap_or(true);
            if !finite {
                self.0 = Some(format!("shape {shape:?}"));
            }
        }
    }
    let mut check = Check(None);
    model.visit(&mut check);
    check.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_parameters_are_found() {
        use burn::module::ModuleMapper;
        use dualpose_model::DualPoseNetConfig;
        struct Poison;
        impl ModuleMapper for Poison {
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                param.map(|t| t.mul_scalar(f32::NAN))
            }
        }
        let device = Device::flex();
        let model = DualPoseNetConfig::small().init(&device).unwrap();
        assert_eq!(first_non_finite_parameter(&model), None);
        let poisoned = model.map(&mut Poison);
        assert!(first_non_finite_parameter(&poisoned).is_some());
    }
}
