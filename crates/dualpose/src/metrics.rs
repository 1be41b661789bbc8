//! `dualpose metrics`: evaluate a folder of NOCS result pickles from any method.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use dualpose_eval::nocs::EvalOptions;
use dualpose_eval::report::score_results_dir;
use dualpose_geometry::iou::IouMode;

/// Arguments of `dualpose metrics`.
#[derive(Debug, Args)]
pub struct MetricsArgs {
    /// Folder of "final results" pickles (every *.pkl below it; one dict or a list of dicts each).
    #[arg(long)]
    pub results: PathBuf,
    /// 3D IoU variant: `legacy` (published NOCS-family numbers) or `fixed` (CATRE's correction).
    #[arg(long, default_value = "legacy", value_parser = parse_iou_mode)]
    pub iou: IouMode,
    /// Write the machine-readable report (percentages, null where undefined) to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Where to write the mAP curves PNG [default: next to --json, else in the results folder].
    #[arg(long)]
    pub curves: Option<PathBuf>,
    /// Evaluate the readable files and list the unreadable ones instead of failing.
    #[arg(long)]
    pub skip_bad: bool,
}

fn parse_iou_mode(s: &str) -> Result<IouMode, String> {
    s.parse()
}

/// Runs the command: prints the tables, writes the JSON report and the curves.
pub fn run(args: MetricsArgs) -> Result<()> {
    if !args.results.is_dir() {
        bail!("--results {}: not a folder", args.results.display());
    }
    let options = EvalOptions {
        iou_mode: args.iou,
        ..EvalOptions::default()
    };
    let scored = score_results_dir(&args.results, options, args.skip_bad)?;
    for error in &scored.bad {
        eprintln!("skipped: {error}");
    }
    print!("{}", scored.report.table());
    if !scored.bad.is_empty() {
        println!("\n{} unreadable file(s) skipped", scored.bad.len());
    }
    let curves = args.curves.clone().unwrap_or_else(|| match &args.json {
        Some(json) => json.with_extension("curves.png"),
        None => args.results.join("mAP_curves.png"),
    });
    scored.write(args.json.as_deref(), Some(&curves))?;
    if let Some(json) = &args.json {
        println!("\nreport: {}", json.display());
    }
    println!("curves: {}", curves.display());
    Ok(())
}
