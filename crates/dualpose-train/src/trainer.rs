//! The training loop: the two-term loss, the step schedule, the JSONL log, validation,
//! checkpoints with exact resume, and the stop rules (a non-finite loss or parameter stops the
//! run and names the last good checkpoint).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::data::dataset::Dataset;
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use dualpose_data::loader::{EpochSampler, Loader, SamplerState, TrainingSet};
use dualpose_io::FolderLock;
use dualpose_model::loss::training_loss;
use dualpose_model::optim::{Adam, AdamSettings};
use dualpose_model::{DualPoseNet, DualPoseNetConfig};

use crate::batch::{CacheDataset, PoseBatcher, TrainingBatch};
use crate::checkpoint::{self, TrainerState};
use crate::config::Config;
use crate::error::{Context, Result, TrainError, fail};
use crate::iterative::train::{IterativeSummary, IterativeTrainer};
use crate::log::{LogLine, TrainLog, plot_log};
use crate::parallel::{LossSettings, LossValues, data_parallel_gradients};
use crate::prepare::prepare_all;
use crate::progress::{Progress, Task};
use crate::schedule::Schedule;

/// How a run starts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TrainOptions {
    /// Continue from the newest checkpoint of the run folder (a run folder with checkpoints is
    /// refused without it).
    pub resume: bool,
    /// Testing aid: make the loss of this (1-based) step NaN.
    pub inject_nan_at: Option<usize>,
}

/// What a finished run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// Steps completed in all.
    pub steps: usize,
    /// The newest checkpoint (`None` when nothing had to be done and none existed).
    pub checkpoint: Option<PathBuf>,
    /// The logged lines, the resumed history included.
    pub log: Vec<LogLine>,
    /// The second stage's run, when `[iterative]` is enabled.
    pub iterative: Option<IterativeSummary>,
}

/// The losses of one step.
#[derive(Debug, Clone, Copy)]
struct StepLosses {
    total: f64,
    explicit: f64,
    implicit: f64,
    lr: f64,
}

/// A training run in a run folder, from its first or its resumed step to `optim.max_steps`.
pub struct Trainer<'a> {
    config: &'a Config,
    model_config: DualPoseNetConfig,
    run_dir: PathBuf,
    _lock: FolderLock,
    device: Device,
    /// The autodiff devices of the data-parallel replicas (empty: one device, no replicas).
    replicas: Vec<Device>,
    /// Always `Some` between steps (the optimizer takes the network by value).
    model: Option<DualPoseNet>,
    optimizer: Adam,
    step: usize,
    sampler_state: SamplerState,
    schedule: Schedule,
    loader: Loader<TrainingBatch>,
    training_instances: usize,
    val_set: Option<CacheDataset>,
    log: TrainLog,
    last_good: Option<PathBuf>,
    options: TrainOptions,
    window: (Instant, usize),
}

/// Trains `config` in `run_dir` on `devices` (plain devices; their autodiff versions are used).
/// One device trains alone; several train data-parallel (see [`crate::parallel`]), the first
/// holding the network, the optimiser and the data; a device may repeat.
///
/// With `[iterative]` enabled the first stage stops at `iterative.start` and the second stage
/// ([`crate::iterative::train`]) trains on the first device from there to `optim.max_steps`.
pub fn train(
    config: &Config,
    run_dir: &Path,
    devices: &[Device],
    options: TrainOptions,
    progress: &dyn Progress,
) -> Result<TrainSummary> {
    let mut summary = Trainer::new(config, run_dir, devices, options, progress)?.run(progress)?;
    if config.iterative.enabled {
        let device = devices
            .first()
            .context("training needs at least one device")?;
        let resume = options.resume || crate::iterative::newest(run_dir)?.is_none();
        let second = IterativeTrainer::new(config, run_dir, device, resume, progress)?;
        summary.iterative = Some(second.run(progress)?);
    }
    Ok(summary)
}

/// The newest checkpoint to resume from, checking the run folder against `resume`.
fn resume_point(run_dir: &Path, resume: bool, progress: &dyn Progress) -> Result<Option<PathBuf>> {
    let existing = checkpoint::list(&run_dir.join("checkpoints"))?;
    match (existing.last(), resume) {
        (Some(_), false) => fail!(
            "{} already has checkpoints; pass --resume to continue it or --out for a new run",
            run_dir.display()
        ),
        (Some((_, dir)), true) => Ok(Some(dir.clone())),
        (None, true) => {
            progress.note(&format!(
                "no checkpoint in {}; starting from scratch",
                run_dir.display()
            ));
            Ok(None)
        }
        (None, false) => Ok(None),
    }
}

/// Opens the training caches (checking them against the network) and the validation cache.
pub(crate) fn open_caches(
    config: &Config,
    model_config: &DualPoseNetConfig,
    progress: &dyn Progress,
) -> Result<(Arc<TrainingSet>, Option<CacheDataset>)> {
    let caches = prepare_all(config, &config.data.cache_dir, progress)?;
    let set = Arc::new(TrainingSet::open(&caches.train)?);
    if (set.grid(), set.n_points()) != (model_config.grid, model_config.n_points) {
        fail!(
            "the caches hold {} x {} maps with {} points but [model] wants grid {} and {} points; run `dualpose prepare` again",
            set.grid(),
            set.grid(),
            set.n_points(),
            model_config.grid,
            model_config.n_points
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

/// The network, optimizer, step and data order to start from. A new network's weights are
/// drawn on the host from `optim.seed`, so every backend starts from the same network.
fn starting_point(
    config: &Config,
    model_config: &DualPoseNetConfig,
    resume_from: Option<&Path>,
    device: &Device,
    progress: &dyn Progress,
) -> Result<(DualPoseNet, Adam, usize, SamplerState)> {
    let o = &config.optim;
    match resume_from {
        Some(dir) => {
            let (model, state) = checkpoint::load_model(dir, device)?;
            if &state.model != model_config {
                fail!(
                    "the [model] section differs from the checkpoint {} (a resumed run keeps its network)",
                    dir.display()
                );
            }
            let host = checkpoint::load_optimizer(dir)?.with_form(o.adam_form);
            let optimizer = Adam::from_host(host, o.optimizer, device);
            progress.note(&format!(
                "resuming from {} (step {})",
                dir.display(),
                state.step
            ));
            Ok((model, optimizer, state.step, state.sampler))
        }
        None => {
            let model = model_config
                .init_seeded(o.seed, device)
                .context("building the network")?;
            let settings = AdamSettings {
                beta_1: o.betas[0] as f32,
                beta_2: o.betas[1] as f32,
                epsilon: o.eps as f32,
                form: o.adam_form,
            };
            let optimizer = Adam::new(settings, o.optimizer, device);
            let state = SamplerState {
                seed: o.seed,
                epoch: 0,
                position: 0,
            };
            Ok((model, optimizer, 0, state))
        }
    }
}

impl<'a> Trainer<'a> {
    /// Prepares the caches, locks the run folder (a second process on the same folder is
    /// refused), writes the resolved `config.toml`, and builds or resumes the network,
    /// optimizer, log and data loader.
    pub fn new(
        config: &'a Config,
        run_dir: &Path,
        devices: &[Device],
        options: TrainOptions,
        progress: &dyn Progress,
    ) -> Result<Self> {
        let Some(device) = devices.first() else {
            fail!("training needs at least one device");
        };
        let batch = config.data.batch_size;
        if !batch.is_multiple_of(devices.len()) {
            fail!(
                "data.batch_size = {batch} does not split evenly over {} devices",
                devices.len()
            );
        }
        let model_config = config.model_config()?;
        let lock = FolderLock::acquire(run_dir).map_err(|e| {
            TrainError::invalid(format!(
                "{e}: another `dualpose train` is writing this run folder (wait for it, or choose another --out)"
            ))
        })?;
        let resume_from = resume_point(run_dir, options.resume, progress)?;
        dualpose_io::write_atomically(
            &run_dir.join("config.toml"),
            config.resolved_toml()?.as_bytes(),
        )
        .with_context(|| format!("writing {}", run_dir.join("config.toml").display()))?;
        let (set, val_set) = open_caches(config, &model_config, progress)?;
        let autodiff = device.clone().autodiff();
        let (model, optimizer, step, sampler_state) = starting_point(
            config,
            &model_config,
            resume_from.as_deref(),
            &autodiff,
            progress,
        )?;
        let log = TrainLog::open(&run_dir.join("log.jsonl"), step, resume_from.is_some())?;
        let sampler = EpochSampler::new(set.len(), batch, sampler_state).map_err(|e| {
            TrainError::invalid(format!(
                "{e} (data.batch_size = {batch}; the caches hold {} instances)",
                set.len()
            ))
        })?;
        let loader = {
            let (dataset, device) = (CacheDataset::new(set.clone()), autodiff.clone());
            Loader::start(
                move |index| dataset.get(index),
                move |records, indices| PoseBatcher.stack(records, indices, &device),
                sampler,
                config.data.augment,
                4,
            )
        };
        Ok(Self {
            config,
            model_config,
            run_dir: run_dir.to_path_buf(),
            _lock: lock,
            device: device.clone(),
            replicas: if devices.len() > 1 {
                devices.iter().map(|d| d.clone().autodiff()).collect()
            } else {
                Vec::new()
            },
            model: Some(model),
            optimizer,
            step,
            sampler_state,
            schedule: Schedule::of(&config.optim),
            loader,
            training_instances: set.len(),
            val_set,
            log,
            last_good: resume_from,
            options,
            window: (Instant::now(), 0),
        })
    }

    /// The network being trained.
    pub fn model(&self) -> Result<&DualPoseNet> {
        self.model
            .as_ref()
            .context("the network was lost in a failed optimizer step")
    }

    /// Steps completed so far.
    pub fn step(&self) -> usize {
        self.step
    }

    /// Trains to `optim.max_steps`, then plots the losses.
    pub fn run(mut self, progress: &dyn Progress) -> Result<TrainSummary> {
        let total = self.config.first_stage_steps();
        progress.note(&format!(
            "training {} parameters on {} instances, steps {}..{total}, batch {} on {} device(s), {} Adam; run folder {}",
            self.model()?.num_params(),
            self.training_instances,
            self.step,
            self.config.data.batch_size,
            self.replicas.len().max(1),
            self.optimizer.kind(),
            self.run_dir.display()
        ));
        let task = progress.task("train", "steps");
        while self.step < total {
            let losses = self.train_step()?;
            let val_loss = self.validate_if_due()?;
            if self.step.is_multiple_of(self.config.log.every)
                || self.step == total
                || val_loss.is_some()
            {
                self.log_step(losses, val_loss, task.as_ref())?;
            }
            if self.step.is_multiple_of(self.config.checkpoint.every) || self.step == total {
                self.save_checkpoint()?;
            }
        }
        drop(task);
        if self.config.log.plots && !self.log.lines().is_empty() {
            let plots = self.run_dir.join("plots");
            std::fs::create_dir_all(&plots)
                .with_context(|| format!("creating {}", plots.display()))?;
            plot_log(self.log.lines(), &plots.join("loss.png"))?;
        }
        Ok(TrainSummary {
            steps: self.step,
            checkpoint: self.last_good.clone(),
            log: self.log.lines().to_vec(),
            iterative: None,
        })
    }

    /// One optimisation step on the next batch; a non-finite loss stops the run.
    fn train_step(&mut self) -> Result<StepLosses> {
        let (loaded, state_after) = self
            .loader
            .next_batch()
            .context("the data loader stopped")?;
        let batch = loaded?;
        let (mut values, grads) = self.gradients(&batch)?;
        if self.options.inject_nan_at == Some(self.step + 1) {
            values.total = f64::NAN;
        }
        if !values.total.is_finite() {
            let indices = &batch.indices;
            let shown: Vec<String> = indices.iter().take(8).map(|i| i.to_string()).collect();
            let more = if indices.len() > 8 { ", ..." } else { "" };
            fail!(
                "the loss became {} at step {} (batch of cache records {}{more}); training stopped without saving. {}; lower optim.lr or check the data",
                values.total,
                self.step + 1,
                shown.join(", "),
                self.last_good_sentence()
            );
        }
        let losses = StepLosses {
            total: values.total,
            explicit: values.explicit,
            implicit: values.implicit,
            lr: self.schedule.at(self.step),
        };
        drop(batch);
        let model = self.model.take().context("the network is missing")?;
        self.model = Some(self.optimizer.step(losses.lr, model, grads)?);
        self.step += 1;
        self.sampler_state = state_after;
        self.window.1 += self.config.data.batch_size;
        Ok(losses)
    }

    /// The loss terms of `batch` and the gradients of its total, on one device or over the
    /// replicas.
    fn gradients(&self, batch: &TrainingBatch) -> Result<(LossValues, GradientsParams)> {
        let o = &self.config.optim;
        let model = self.model()?;
        let TrainingBatch { input, targets, .. } = batch;
        if !self.replicas.is_empty() {
            let loss = LossSettings {
                kind: o.loss,
                lambda: o.lambda_implicit,
            };
            return data_parallel_gradients(
                model,
                input,
                targets,
                &self.replicas,
                &self.device,
                loss,
            );
        }
        let out = model.forward(input.clone());
        let terms = training_loss(
            &out,
            targets,
            input.points.clone(),
            o.loss,
            o.lambda_implicit,
        );
        let values = LossValues {
            total: scalar(terms.total.clone()),
            explicit: scalar(terms.explicit),
            implicit: scalar(terms.implicit),
        };
        Ok((
            values,
            GradientsParams::from_grads(terms.total.backward(), model),
        ))
    }

    /// The validation loss when validation is due at this step and a validation split exists.
    fn validate_if_due(&self) -> Result<Option<f64>> {
        let every = self.config.eval.every;
        match &self.val_set {
            Some(val) if every > 0 && self.step.is_multiple_of(every) => Ok(Some(validation_loss(
                &self.model()?.valid(),
                val,
                self.config,
                &self.device,
            )?)),
            _ => Ok(None),
        }
    }

    /// Appends a log line and updates the progress message.
    fn log_step(&mut self, l: StepLosses, val_loss: Option<f64>, task: &dyn Task) -> Result<()> {
        let seconds = self.window.0.elapsed().as_secs_f64();
        let line = LogLine {
            step: self.step,
            loss: l.total,
            loss_exp: l.explicit,
            loss_im: l.implicit,
            lr: l.lr,
            samples_per_s: self.window.1 as f64 / seconds.max(1e-9),
            val_loss,
        };
        task.update(
            self.step,
            self.config.first_stage_steps(),
            &format!(
                "loss {:.4} (exp {:.4}, im {:.4}), lr {:.2e}, {:.1} samples/s{}",
                l.total,
                l.explicit,
                l.implicit,
                l.lr,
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
        let model = self.model()?;
        if let Some(bad) = first_non_finite_parameter(model) {
            fail!(
                "a parameter of {bad} is not finite at step {}; training stopped without saving. {}",
                self.step,
                self.last_good_sentence()
            );
        }
        let state = TrainerState {
            step: self.step,
            sampler: self.sampler_state,
            model: self.model_config.clone(),
            checksums: Default::default(),
        };
        let saved = checkpoint::save(
            &self.run_dir.join("checkpoints"),
            model,
            &self.optimizer,
            &state,
            self.config.checkpoint.keep,
        )?;
        self.last_good = Some(saved);
        Ok(())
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

/// The value of a one-element loss tensor.
fn scalar(t: Tensor<1>) -> f64 {
    f64::from(t.into_scalar::<f32>())
}

/// Mean total loss over the validation cache (batches of the training size, no gradients).
pub fn validation_loss(
    model: &DualPoseNet,
    dataset: &CacheDataset,
    config: &Config,
    device: &Device,
) -> Result<f64> {
    let batch = config.data.batch_size.max(1);
    let (mut sum, mut count) = (0.0, 0usize);
    let indices: Vec<usize> = (0..dataset.len()).collect();
    for chunk in indices.chunks(batch) {
        let records = dataset.get_many(chunk.to_vec())?;
        let TrainingBatch { input, targets, .. } =
            PoseBatcher.stack(records, chunk.to_vec(), device)?;
        let out = model.forward(input.clone());
        let terms = training_loss(
            &out,
            &targets,
            input.points,
            config.optim.loss,
            config.optim.lambda_implicit,
        );
        sum += scalar(terms.total) * chunk.len() as f64;
        count += chunk.len();
    }
    Ok(if count == 0 {
        f64::NAN
    } else {
        sum / count as f64
    })
}

/// The first parameter tensor (by its shape) holding a NaN or an infinity, if any.
pub fn first_non_finite_parameter<M: Module>(model: &M) -> Option<String> {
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
