//! The `--config FILE` and `--set key=value` options shared by the commands that read a
//! configuration.

use std::path::PathBuf;

use anyhow::Result;
use dualpose_train::Config;

/// `--config` and the repeatable `--set`.
#[derive(Debug, clap::Args)]
pub struct ConfigArgs {
    /// The TOML configuration.
    #[arg(long)]
    pub config: PathBuf,
    /// Override a configuration value (repeatable), e.g. `--set optim.max_steps=20`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigArgs {
    /// Loads the configuration with the overrides.
    pub fn load(&self) -> Result<Config> {
        Ok(Config::load(&self.config, &self.set)?)
    }

    /// The configuration file's stem (the default run folder name).
    pub fn stem(&self) -> Option<String> {
        self.config
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
    }
}
