//! `dualpose train`: the training loop with the two losses, the step schedule, logs, plots,
//! checkpoints and exact resume.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::data::dataset::Dataset;
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::Device;
use clap::Args;
use dualpose_data::loader::{EpochSampler, Loader, SamplerState, TrainingSet};
use dualpose_model::DualPoseNet;
use dualpose_model::loss::{LossKind, training_loss};
use dualpose_model::optim::FusedAdam;
use serde::{Deserialize, Serialize};

use crate::backend::device_for;
use crate::batch::{CacheDataset, PoseBatcher, TrainingBatch};
use crate::checkpoint::{self, TrainerState};
use crate::config::{Config, ConfigArgs};
use crate::prepare::prepare_all;
use crate::progress::Progress;

/// Options of `dualpose train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The configuration and its overrides.
    #[command(flatten)]
    config: ConfigArgs,
    /// Run folder (default: `runs/<config file stem>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue from the newest checkpoint of the run folder.
    #[arg(long)]
    resume: bool,
    /// Backend: flex (default CPU), ndarray or wgpu.
    #[arg(long, default_value = "flex")]
    backend: String,
    /// Testing aid: make the loss of this step NaN.
    #[arg(long, hide = true)]
    inject_nan_at: Option<usize>,
}

/// The step schedule: `max(lr * rate^floor(step / every), floor)` for 0-based `step`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Initial rate.
    pub lr: f64,
    /// Decay factor.
    pub rate: f64,
    /// Steps per decay.
    pub every: usize,
    /// Lowest rate.
    pub floor: f64,
}

impl Schedule {
    /// The learning rate of 0-based step `step`.
    pub fn at(&self, step: usize) -> f64 {
        let decays = (step / self.every.max(1)) as i32;
        (self.lr * self.rate.powi(decays)).max(self.floor)
    }
}

/// One line of `log.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine {
    /// Steps completed.
    pub step: usize,
    /// Total loss of the step's batch.
    pub loss: f64,
    /// Explicit term.
    pub loss_exp: f64,
    /// Implicit term.
    pub loss_im: f64,
    /// Learning rate used.
    pub lr: f64,
    /// Training throughput since the previous line.
    pub samples_per_s: f64,
    /// Validation loss when validation ran at this step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_loss: Option<f64>,
}

fn loss_kind(config: &Config) -> LossKind {
    if config.optim.loss == "l2" {
        LossKind::L2
    } else {
        LossKind::Huber
    }
}

/// Mean total loss over the validation cache (batches of the training size, no gradients).
fn validation_loss(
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
            loss_kind(config),
            config.optim.lambda_implicit,
        );
        sum += f64::from(terms.total.into_scalar::<f32>()) * chunk.len() as f64;
        count += chunk.len();
    }
    Ok(if count == 0 {
        f64::NAN
    } else {
        sum / count as f64
    })
}

/// Reads `log.jsonl`, keeping the lines up to `last_step`.
fn read_log(path: &Path, last_step: usize) -> Result<Vec<LogLine>> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(Vec::new());
    };
    let mut lines = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let parsed: LogLine = serde_json::from_str(line)
            .with_context(|| format!("{} line {}", path.display(), i + 1))?;
        if parsed.step <= last_step {
            lines.push(parsed);
        }
    }
    Ok(lines)
}

fn write_log(path: &Path, lines: &[LogLine]) -> Result<()> {
    let mut text = String::new();
    for line in lines {
        text.push_str(&serde_json::to_string(line)?);
        text.push('\n');
    }
    dualpose_data::write_atomically(path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// Loss curves (and validation loss) of a log as a PNG.
pub fn plot_log(lines: &[LogLine], path: &Path) -> Result<()> {
    use dualpose_plot::{Chart, Figure, Series};
    let series = |f: &dyn Fn(&LogLine) -> Option<f64>| -> Vec<(f64, f64)> {
        lines
            .iter()
            .filter_map(|l| {
                f(l).filter(|v| v.is_finite() && *v > 0.0)
                    .map(|v| (l.step as f64, v))
            })
            .collect()
    };
    let mut losses = Chart::new("training loss", "step", "loss")
        .with_log_y()
        .with_series(Series::new("total", series(&|l| Some(l.loss))).styled([0, 0, 0], 2))
        .with_series(Series::new("explicit", series(&|l| Some(l.loss_exp))))
        .with_series(Series::new("implicit", series(&|l| Some(l.loss_im))));
    let val = series(&|l| l.val_loss);
    if !val.is_empty() {
        losses = losses.with_series(Series::new("validation", val).styled([200, 30, 30], 2));
    }
    let lr = Chart::new("learning rate", "step", "lr")
        .with_log_y()
        .with_series(Series::new("lr", series(&|l| Some(l.lr))));
    Figure::new(vec![losses, lr], 2)
        .save_png(path)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
}

/// Options of `dualpose plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// A run folder (with `log.jsonl`).
    #[arg(long)]
    run: PathBuf,
    /// Output PNG (default: `<run>/plots/loss.png`).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs `dualpose plot`: the loss curves of a run so far (also while it trains).
pub fn plot(args: PlotArgs) -> Result<()> {
    let log_path = args.run.join("log.jsonl");
    if !log_path.is_file() {
        bail!("{}: no log.jsonl (not a run folder?)", args.run.display());
    }
    let lines = read_log(&log_path, usize::MAX)?;
    if lines.is_empty() {
        bail!("{}: no logged step yet", log_path.display());
    }
    let out = args
        .out
        .unwrap_or_else(|| args.run.join("plots").join("loss.png"));
    if let Some(parent) = out.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    plot_log(&lines, &out)?;
    println!(
        "{} logged steps (last {}) plotted to {}",
        lines.len(),
        lines[lines.len() - 1].step,
        out.display()
    );
    Ok(())
}

/// The first parameter tensor (by its shape) holding a NaN or an infinity, if any.
fn first_non_finite_parameter(model: &DualPoseNet) -> Option<String> {
    struct Check(Option<String>);
    impl burn::module::ModuleVisitor for Check {
        fn visit_float<const D: usize>(
            &mut self,
            param: &burn::module::Param<burn::tensor::Tensor<D>>,
        ) {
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

/// The last good checkpoint for an error message.
fn describe_checkpoint(dir: Option<&Path>) -> String {
    dir.map_or("none was written yet".to_string(), |d| {
        d.display().to_string()
    })
}

/// Runs `dualpose train`.
pub fn run(args: TrainArgs) -> Result<()> {
    let config = args.config.load()?;
    let stem = args
        .config
        .config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    let run_dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(stem));
    train(&config, &run_dir, &args)
}

fn train(config: &Config, run_dir: &Path, args: &TrainArgs) -> Result<()> {
    let model_config = config.model_config()?;
    let checkpoints = run_dir.join("checkpoints");
    let existing = checkpoint::list(&checkpoints)?;
    let resume_from = match (existing.last(), args.resume) {
        (Some(_), false) => bail!(
            "{} already has checkpoints; pass --resume to continue it or --out for a new run",
            run_dir.display()
        ),
        (Some((_, dir)), true) => Some(dir.clone()),
        (None, true) => {
            eprintln!(
                "no checkpoint in {}; starting from scratch",
                run_dir.display()
            );
            None
        }
        (None, false) => None,
    };
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    dualpose_data::write_atomically(
        &run_dir.join("config.toml"),
        config.resolved_toml()?.as_bytes(),
    )?;

    let (train_dirs, val_dir) = prepare_all(config, &config.data.cache_dir)?;
    let set = Arc::new(TrainingSet::open(&train_dirs)?);
    if (set.grid(), set.n_points()) != (model_config.grid, model_config.n_points) {
        bail!(
            "the caches hold {} x {} maps with {} points but [model] wants grid {} and {} points; run `dualpose prepare` again",
            set.grid(),
            set.grid(),
            set.n_points(),
            model_config.grid,
            model_config.n_points
        );
    }
    let val_set = val_dir
        .as_ref()
        .map(|d| TrainingSet::open(std::slice::from_ref(d)))
        .transpose()?
        .filter(|s| !s.is_empty())
        .map(|s| CacheDataset::new(Arc::new(s)));

    let base = device_for(&args.backend)?;
    let device = base.clone().autodiff();
    let o = &config.optim;
    let (mut model, mut optimizer, mut step, mut sampler_state) = match &resume_from {
        Some(dir) => {
            let (model, state) = checkpoint::load_model(dir, &device)?;
            if state.model != model_config {
                bail!(
                    "the [model] section differs from the checkpoint {} (a resumed run keeps its network)",
                    dir.display()
                );
            }
            let optimizer = checkpoint::load_optimizer(dir)?;
            eprintln!("resuming from {} (step {})", dir.display(), state.step);
            (model, optimizer, state.step, state.sampler)
        }
        None => {
            device.seed(o.seed);
            let model = model_config.init(&device).context("building the network")?;
            let optimizer = FusedAdam::new(o.betas[0] as f32, o.betas[1] as f32, o.eps as f32);
            let state = SamplerState {
                seed: o.seed,
                epoch: 0,
                position: 0,
            };
            (model, optimizer, 0, state)
        }
    };
    let log_path = run_dir.join("log.jsonl");
    let mut log = read_log(&log_path, step)?;
    if resume_from.is_none() {
        log.clear();
    }
    write_log(&log_path, &log)?;
    let mut log_file = std::fs::OpenOptions::new()
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;

    let schedule = Schedule {
        lr: o.lr,
        rate: o.lr_decay_rate,
        every: o.lr_decay_steps,
        floor: o.lr_floor,
    };
    let batch = config.data.batch_size;
    let sampler = EpochSampler::new(set.len(), batch, sampler_state).map_err(|e| {
        anyhow::anyhow!(
            "{e} (data.batch_size = {batch}; the caches hold {} instances)",
            set.len()
        )
    })?;
    let loader = {
        let (dataset, device) = (CacheDataset::new(set.clone()), device.clone());
        Loader::start(
            move |index| dataset.get(index),
            move |records, indices| PoseBatcher.stack(records, indices, &device),
            sampler,
            config.data.augment,
            4,
        )
    };
    let kind = loss_kind(config);
    let total = o.max_steps;
    println!(
        "training {} parameters on {} instances ({} backend), steps {step}..{total}, batch {batch}; run folder {}",
        model.num_params(),
        set.len(),
        args.backend,
        run_dir.display()
    );
    let progress = Progress::new("train", "steps");
    let mut last_good = resume_from.clone();
    let mut window_start = Instant::now();
    let mut window_samples = 0usize;
    while step < total {
        let (loaded, state_after) = loader.next_batch().context("the data loader stopped")?;
        let TrainingBatch {
            input,
            targets,
            indices,
        } = loaded?;
        let out = model.forward(input.clone());
        let terms = training_loss(
            &out,
            &targets,
            input.points.clone(),
            kind,
            o.lambda_implicit,
        );
        let mut loss = f64::from(terms.total.clone().into_scalar::<f32>());
        if args.inject_nan_at == Some(step + 1) {
            loss = f64::NAN;
        }
        if !loss.is_finite() {
            let kept = describe_checkpoint(last_good.as_deref());
            let shown: Vec<String> = indices.iter().take(8).map(|i| i.to_string()).collect();
            let more = if indices.len() > 8 { ", ..." } else { "" };
            bail!(
                "the loss became {loss} at step {} (batch of cache records {}{more}); training stopped without saving. \
                 The last good checkpoint is {kept}; lower optim.lr or check the data, then continue with --resume",
                step + 1,
                shown.join(", ")
            );
        }
        let loss_exp = f64::from(terms.explicit.clone().into_scalar::<f32>());
        let loss_im = f64::from(terms.implicit.clone().into_scalar::<f32>());
        let lr = schedule.at(step);
        let grads = GradientsParams::from_grads(terms.total.backward(), &model);
        model = optimizer.step(lr, model, grads);
        step += 1;
        sampler_state = state_after;
        window_samples += batch;

        let mut val_loss = None;
        if config.eval.every > 0
            && step % config.eval.every == 0
            && let Some(val) = &val_set
        {
            val_loss = Some(validation_loss(&model.valid(), val, config, &base)?);
        }
        if step % config.log.every == 0 || step == total || val_loss.is_some() {
            let seconds = window_start.elapsed().as_secs_f64();
            let line = LogLine {
                step,
                loss,
                loss_exp,
                loss_im,
                lr,
                samples_per_s: window_samples as f64 / seconds.max(1e-9),
                val_loss,
            };
            writeln!(log_file, "{}", serde_json::to_string(&line)?)
                .with_context(|| format!("writing {}", log_path.display()))?;
            progress.update(
                step,
                total,
                &format!(
                    ", loss {loss:.4} (exp {loss_exp:.4}, im {loss_im:.4}), lr {lr:.2e}, {:.1} samples/s{}",
                    line.samples_per_s,
                    val_loss.map_or(String::new(), |v| format!(", val {v:.4}"))
                ),
            );
            log.push(line);
            window_start = Instant::now();
            window_samples = 0;
        }
        if step % config.checkpoint.every == 0 || step == total {
            if let Some(bad) = first_non_finite_parameter(&model) {
                let kept = describe_checkpoint(last_good.as_deref());
                bail!(
                    "a parameter of {bad} is not finite at step {step}; training stopped without saving. \
                     The last good checkpoint is {kept}"
                );
            }
            let state = TrainerState {
                step,
                sampler: sampler_state,
                model: model_config.clone(),
            };
            last_good = Some(checkpoint::save(
                &checkpoints,
                &model,
                &optimizer,
                &state,
                config.checkpoint.keep,
            )?);
        }
    }
    drop(loader);
    if config.log.plots && !log.is_empty() {
        let plots = run_dir.join("plots");
        std::fs::create_dir_all(&plots)?;
        plot_log(&log, &plots.join("loss.png"))?;
    }
    match &last_good {
        Some(dir) => println!("done: {step} steps; checkpoint {}", dir.display()),
        None => println!("nothing to do: the run already has {step} of {total} steps"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_parameters_are_found() {
        use burn::module::{ModuleMapper, Param};
        use burn::tensor::Tensor;
        struct Poison;
        impl ModuleMapper for Poison {
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                param.map(|t| t.mul_scalar(f32::NAN))
            }
        }
        let device = crate::backend::device_for("flex").unwrap();
        let model = dualpose_model::DualPoseNetConfig::small()
            .init(&device)
            .unwrap();
        assert_eq!(first_non_finite_parameter(&model), None);
        let poisoned = model.map(&mut Poison);
        assert!(first_non_finite_parameter(&poisoned).is_some());
    }

    #[test]
    fn schedule_halves_at_the_decay_points_and_stops_at_the_floor() {
        let s = Schedule {
            lr: 1e-4,
            rate: 0.5,
            every: 50_000,
            floor: 1e-6,
        };
        assert_eq!(s.at(0), 1e-4);
        assert_eq!(s.at(49_999), 1e-4);
        assert_eq!(s.at(50_000), 5e-5);
        assert_eq!(s.at(100_000), 2.5e-5);
        assert_eq!(s.at(299_999), 1e-4 / 32.0);
        assert_eq!(s.at(10_000_000), 1e-6);
    }
}
