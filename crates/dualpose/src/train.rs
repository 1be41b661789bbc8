//! `dualpose train` and `dualpose plot`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use dualpose_train::plot_run;
use dualpose_train::{TrainOptions, train};

use crate::backend::BackendArg;
use crate::config::ConfigArgs;
use dualpose_train::progress::Bars;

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
    /// Train only the second stage (DualPoseNet (Iterative)) on the newest first-stage
    /// checkpoint of the run folder: `iterative.start` becomes that checkpoint's step and the
    /// second stage trains the configuration's `optim.max_steps - iterative.start` steps.
    #[arg(long)]
    second_stage: bool,
    #[command(flatten)]
    backend: BackendArg,
    /// Data-parallel training over these device indices of the backend, e.g. `0,1` (sets
    /// `train.devices`; an index may repeat: `0,0` runs two replicas on one device). The
    /// global batch `data.batch_size` is split evenly over them.
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    devices: Option<Vec<usize>>,
    /// Testing aid: make the loss of this step NaN.
    #[arg(long, hide = true)]
    inject_nan_at: Option<usize>,
}

/// Runs `dualpose train`.
pub fn run(mut args: TrainArgs) -> Result<()> {
    if let Some(list) = &args.devices {
        let list: Vec<String> = list.iter().map(|i| i.to_string()).collect();
        args.config
            .set
            .push(format!("train.devices=[{}]", list.join(",")));
    }
    let config = args.config.load()?;
    let run_dir = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(args.config.stem().unwrap_or_else(|| "run".into()))
    });
    let options = TrainOptions {
        resume: args.resume,
        second_stage_only: args.second_stage,
        inject_nan_at: args.inject_nan_at,
    };
    let bars = Bars::new();
    let devices = args.backend.backend.devices(&config.train.devices)?;
    println!(
        "backend: {}{}",
        args.backend.backend,
        match devices.len() {
            1 => String::new(),
            n => format!(", {n} replicas (devices {:?})", config.train.devices),
        }
    );
    let summary = train(&config, &run_dir, &devices, options, &bars)?;
    let text = summary.describe(&config, args.second_stage);
    if !text.is_empty() {
        println!("{text}");
    }
    Ok(())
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

/// Runs `dualpose plot`: the loss curves of a run so far (also while it trains), and of its
/// second stage when it has one.
pub fn plot(args: PlotArgs) -> Result<()> {
    for (lines, out) in plot_run(&args.run, args.out.as_deref())? {
        let last = lines.last().map_or(0, |l| l.step);
        println!(
            "{} logged steps (last {last}) plotted to {}",
            lines.len(),
            out.display()
        );
    }
    Ok(())
}
