//! The options shared by several commands: `--config FILE` with `--set key=value` (required or
//! optional) and `--checkpoint`.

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

/// `--config` and `--set` where the configuration is optional (`dualpose infer`: default, the
/// run folder's `config.toml`).
#[derive(Debug, clap::Args)]
pub struct OptionalConfigArgs {
    /// The configuration whose `[infer]` and `[refine]` sections apply (default: the
    /// `config.toml` that training wrote into the checkpoint's run folder).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override a configuration value (repeatable), e.g. `--set refine.max_iters=20`.
    #[arg(long = "set", value_name = "KEY=VALUE", requires = "config")]
    pub set: Vec<String>,
}

impl OptionalConfigArgs {
    /// The configuration with the overrides, when one was given.
    pub fn load(&self) -> Result<Option<Config>> {
        self.config
            .as_ref()
            .map(|path| Ok(Config::load(path, &self.set)?))
            .transpose()
    }
}

/// `--checkpoint`.
#[derive(Debug, clap::Args)]
pub struct CheckpointArg {
    /// A checkpoint folder, its `model.bpk`, or a run folder (its newest checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
}
