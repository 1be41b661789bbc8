//! Training the second stage: steps `iterative.start..optim.max_steps` on the training caches,
//! the first stage frozen at its checkpoint of step `start`, with checkpoints, exact resume and
//! a log in `<run>/iterative/`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::data::dataset::Dataset;
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::Device;
use dualpose_data::loader::{EpochSampler, Loader, SamplerState};
use dualpose_io::FolderLock;
use dualpose_model::DualPoseNet;
use dualpose_model::iterative::{ResidualRefiner, ResidualRefinerConfig};
use dualpose_model::optim::{Adam, AdamSettings};

use super::{
    DatasetFamily, FirstStageRef, IterativeState, family_of, first_stage, load_optimizer,
    load_refiner, newest, stage_dir, stage_loss, symmetric_of,
};
use crate::batch::{CacheDataset, PoseBatcher, TrainingBatch};
use crate::checkpoint;
use crate::config::Config;
use crate::error::{Context, Result, TrainError, fail};
use crate::log::{LogLine, TrainLog};
use crate::progress::{Progress, Task};

/// What the second stage's training did.
#[derive(Debug, Clone, PartialEq)]
pub struct IterativeSummary {
    /// Steps completed (over both stages).
    pub steps: usize,
    /// The newest second-stage checkpoint.
    pub checkpoint: Option<PathBuf>,
    /// The logged lines (`loss`: mean over the iterations; `loss_exp`: the first iteration's;
    /// `loss_im`: the last iteration's).
    pub log: Vec<LogLine>,
}

/// The second stage's run: the frozen first stage, the refiner and its optimizer.
pub struct IterativeTrainer<'a> {
    config: &'a Config,
    run_dir: PathBuf,
    _lock: FolderLock,
    first: DualPoseNet,
    first_ref: FirstStageRef,
    refiner_config: ResidualRefinerConfig,
    refiner: Option<ResidualRefiner>,
    optimizer: Adam,
    autodiff: Device,
    step: usize,
    sampler_state: SamplerState,
    loader: Loader<TrainingBatch>,
    family: DatasetFamily,
    log: TrainLog,
    last_good: Option<PathBuf>,
    window: (Instant, usize),
}

/// The refiner, optimizer, step and data order to start from: the newest second-stage
/// checkpoint, or a new refiner at step `iterative.start` (the data order continuing the first
/// stage's).
fn starting_point(
    config: &Config,
    refiner_config: &ResidualRefinerConfig,
    resume_from: Option<&Path>,
    first_dir: &Path,
    first_ref: &FirstStageRef,
    device: &Device,
) -> Result<(ResidualRefiner, Adam, usize, SamplerState)> {
    let o = &config.optim;
    if let Some(dir) = resume_from {
        let (refiner, state) = load_refiner(dir, device)?;
        if &state.refiner != refiner_config || &state.first_stage != first_ref {
            fail!(
                "{} was trained with another [iterative] network or first stage (a resumed run keeps both)",
                dir.display()
            );
        }
        let host = load_optimizer(dir)?.with_form(o.adam_form);
        return Ok((
            refiner,
            Adam::from_host(host, o.optimizer, device),
            state.step,
            state.sampler,
        ));
    }
    let refiner = refiner_config
        .init_seeded(o.seed.wrapping_add(1), device)
        .map_err(|e| TrainError::invalid(format!("[iterative]: {e}")))?;
    let settings = AdamSettings {
        beta_1: o.betas[0] as f32,
        beta_2: o.betas[1] as f32,
        epsilon: o.eps as f32,
        form: o.adam_form,
    };
    let sampler = checkpoint::read_state(first_dir)?.sampler;
    Ok((
        refiner,
        Adam::new(settings, o.optimizer, device),
        first_ref.step,
        sampler,
    ))
}

impl<'a> IterativeTrainer<'a> {
    /// Locks the run folder, loads the first stage's checkpoint of step `iterative.start`, and
    /// builds or resumes the refiner (a second stage is resumed only with `resume`, like the
    /// first).
    pub fn new(
        config: &'a Config,
        run_dir: &Path,
        device: &Device,
        resume: bool,
        progress: &dyn Progress,
    ) -> Result<Self> {
        let lock = FolderLock::acquire(run_dir).map_err(|e| {
            TrainError::invalid(format!(
                "{e}: another `dualpose train` is writing this run folder"
            ))
        })?;
        let start = config.iterative.start;
        let first_dir = checkpoint::step_dir(&run_dir.join("checkpoints"), start);
        if !first_dir.join(checkpoint::STATE_FILE).is_file() {
            fail!(
                "the second stage starts from the first stage's checkpoint of step {start}, and {} is missing",
                first_dir.display()
            );
        }
        let first_ref = FirstStageRef::of(&first_dir)?;
        let (first, _) = checkpoint::load_model(&first_dir, device)?;
        let refiner_config = config.iterative_config()?;
        let resume_from = match (newest(run_dir)?, resume) {
            (Some(_), false) => fail!(
                "{} already has second-stage checkpoints; pass --resume to continue it",
                stage_dir(run_dir).display()
            ),
            (found, _) => found,
        };
        let autodiff = device.clone().autodiff();
        let (refiner, optimizer, step, sampler_state) = starting_point(
            config,
            &refiner_config,
            resume_from.as_deref(),
            &first_dir,
            &first_ref,
            &autodiff,
        )?;
        let set = crate::trainer::open_caches(config, &config.model_config()?, progress)?.0;
        let batch = config.data.batch_size;
        let sampler = EpochSampler::new(set.len(), batch, sampler_state)
            .map_err(|e| TrainError::invalid(format!("{e} (data.batch_size = {batch})")))?;
        let loader = {
            let (dataset, device) = (CacheDataset::new(set), device.clone());
            Loader::start(
                move |index| dataset.get(index),
                move |records, indices| PoseBatcher.stack(records, indices, &device),
                sampler,
                config.data.augment,
                4,
            )
        };
        std::fs::create_dir_all(stage_dir(run_dir))
            .with_context(|| format!("creating {}", stage_dir(run_dir).display()))?;
        let log = TrainLog::open(
            &stage_dir(run_dir).join("log.jsonl"),
            step,
            resume_from.is_some(),
        )?;
        Ok(Self {
            config,
            run_dir: run_dir.to_path_buf(),
            _lock: lock,
            first,
            first_ref,
            refiner_config,
            refiner: Some(refiner),
            optimizer,
            autodiff,
            step,
            sampler_state,
            loader,
            family: family_of(config)?,
            log,
            last_good: resume_from,
            window: (Instant::now(), 0),
        })
    }

    /// Steps completed so far (over both stages).
    pub fn step(&self) -> usize {
        self.step
    }

    /// The refiner being trained.
    pub fn refiner(&self) -> Result<&ResidualRefiner> {
        self.refiner
            .as_ref()
            .context("the refiner was lost in a failed optimizer step")
    }

    /// Trains to `optim.max_steps`.
    pub fn run(mut self, progress: &dyn Progress) -> Result<IterativeSummary> {
        let total = self.config.optim.max_steps;
        progress.note(&format!(
            "second stage: training {} parameters, steps {}..{total}, {} iterations, first stage frozen at step {}",
            self.refiner()?.num_params(),
            self.step,
            self.config.iterative.iterations,
            self.first_ref.step
        ));
        let task = progress.task("iterative", "steps");
        while self.step < total {
            let (values, lr) = self.train_step()?;
            if self.step.is_multiple_of(self.config.log.every) || self.step == total {
                self.log_step(&values, lr, task.as_ref())?;
            }
            if self.step.is_multiple_of(self.config.checkpoint.every) || self.step == total {
                self.save_checkpoint()?;
            }
        }
        Ok(IterativeSummary {
            steps: self.step,
            checkpoint: self.last_good.clone(),
            log: self.log.lines().to_vec(),
        })
    }

    /// The learning rate of the current step.
    fn lr(&self) -> f64 {
        let it = &self.config.iterative;
        let done = self.step - self.first_ref.step;
        let halvings = done.checked_div(it.lr_decay_steps).unwrap_or(0);
        it.lr * 0.5f64.powi(halvings.min(60) as i32)
    }

    /// One optimisation step; a non-finite loss stops the run.
    fn train_step(&mut self) -> Result<(Vec<f64>, f64)> {
        let (loaded, state_after) = self
            .loader
            .next_batch()
            .context("the data loader stopped")?;
        let batch = loaded?;
        let it = &self.config.iterative;
        let first = first_stage(&self.first, &batch, it.loss_points);
        let symmetric = symmetric_of(&batch.classes, self.family);
        let refiner = self.refiner()?;
        let (loss, values) = stage_loss(refiner, first, &symmetric, it.iterations, &self.autodiff);
        if values.iter().any(|v| !v.is_finite()) {
            fail!(
                "the second stage's loss became {values:?} at step {}; training stopped without saving (lower iterative.lr)",
                self.step + 1
            );
        }
        let grads = GradientsParams::from_grads(loss.backward(), refiner);
        let lr = self.lr();
        let refiner = self.refiner.take().context("the refiner is missing")?;
        self.refiner = Some(self.optimizer.step(lr, refiner, grads)?);
        self.step += 1;
        self.sampler_state = state_after;
        self.window.1 += self.config.data.batch_size;
        Ok((values, lr))
    }

    fn log_step(&mut self, values: &[f64], lr: f64, task: &dyn Task) -> Result<()> {
        let seconds = self.window.0.elapsed().as_secs_f64();
        let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
        let line = LogLine {
            step: self.step,
            loss: mean,
            loss_exp: values.first().copied().unwrap_or(f64::NAN),
            loss_im: values.last().copied().unwrap_or(f64::NAN),
            lr,
            samples_per_s: self.window.1 as f64 / seconds.max(1e-9),
            val_loss: None,
        };
        task.update(
            self.step,
            self.config.optim.max_steps,
            &format!(
                "ADD/d first {:.4}, last {:.4}, lr {lr:.2e}, {:.1} samples/s",
                line.loss_exp, line.loss_im, line.samples_per_s
            ),
        );
        self.log.push(line)?;
        self.window = (Instant::now(), 0);
        Ok(())
    }

    fn save_checkpoint(&mut self) -> Result<()> {
        let refiner = self.refiner()?;
        if let Some(bad) = crate::trainer::first_non_finite_parameter(refiner) {
            fail!(
                "a second-stage parameter of {bad} is not finite at step {}; training stopped without saving",
                self.step
            );
        }
        let state = IterativeState {
            step: self.step,
            sampler: self.sampler_state,
            refiner: self.refiner_config.clone(),
            iterations: self.config.iterative.iterations,
            first_stage: self.first_ref.clone(),
            checksums: Default::default(),
        };
        self.last_good = Some(super::save(
            &self.run_dir,
            refiner,
            &self.optimizer,
            &state,
            self.config.checkpoint.keep,
        )?);
        Ok(())
    }
}
