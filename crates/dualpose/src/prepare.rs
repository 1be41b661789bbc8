//! `dualpose prepare`: the configured datasets as training caches.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use dualpose_train::{prepare_all, verify_caches};

use crate::config::ConfigArgs;
use dualpose_train::progress::Bars;

/// Options of `dualpose prepare`.
#[derive(Debug, Args)]
pub struct PrepareArgs {
    /// The configuration and its overrides.
    #[command(flatten)]
    config: ConfigArgs,
    /// Cache folder (default: `data.cache_dir`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also check every shard of the caches against its checksum (reads them whole).
    #[arg(long)]
    verify: bool,
}

/// Runs `dualpose prepare`.
pub fn run(args: PrepareArgs) -> Result<()> {
    let config = args.config.load()?;
    let out = args.out.unwrap_or_else(|| config.data.cache_dir.clone());
    let bars = Bars::new();
    let caches = prepare_all(&config, &out, &bars)?;
    let resolved = out.join("config.toml");
    dualpose_io::write_atomically(&resolved, config.resolved_toml()?.as_bytes())
        .with_context(|| format!("writing {}", resolved.display()))?;
    if args.verify {
        let records = verify_caches(&caches, &bars)?;
        println!("verified: {records} records, every shard matches its checksum");
    }
    Ok(())
}
