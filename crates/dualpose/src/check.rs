//! `dualpose check-data`: every file the configuration's splits name, read once.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use dualpose_train::{SplitSelection, check_data};

use crate::config::ConfigArgs;
use dualpose_train::progress::Bars;

/// A split of the configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Split {
    /// Every `[[data.train]]` source.
    Train,
    /// `[data.val]`.
    Val,
    /// `[data.test]`.
    Test,
}

/// Options of `dualpose check-data`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// The configuration and its overrides.
    #[command(flatten)]
    config: ConfigArgs,
    /// Only these splits (repeatable; default: all).
    #[arg(long, value_enum)]
    split: Vec<Split>,
    /// Also write the reports as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Runs `dualpose check-data`: prints a report per split and fails when any found a problem.
pub fn run(args: CheckArgs) -> Result<()> {
    let config = args.config.load()?;
    let selection = if args.split.is_empty() {
        SplitSelection::default()
    } else {
        SplitSelection {
            train: args.split.contains(&Split::Train),
            val: args.split.contains(&Split::Val),
            test: args.split.contains(&Split::Test),
        }
    };
    let reports = check_data(&config, selection, &Bars::new())?;
    for report in &reports {
        println!("{report}");
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&reports)?;
        dualpose_io::write_atomically(path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let bad = reports.iter().filter(|r| !r.is_clean()).count();
    if bad > 0 {
        bail!(
            "{bad} of {} splits have problems (listed above)",
            reports.len()
        );
    }
    Ok(())
}
