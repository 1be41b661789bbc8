//! Training, evaluation and inference of DualPoseNet: everything the `dualpose` command runs,
//! as a library.
//!
//! - [`config`]: the TOML configuration (`[data]`, `[model]`, `[optim]`, …) with `--set`
//!   overrides; errors name the key.
//! - [`prepare`]: from dataset sections to training caches (generating the synthetic dataset
//!   when asked), and cache verification.
//! - [`batch`]: the caches as a Burn `Dataset` and a `Batcher` of input and target tensors.
//! - [`run`]: the one training loop for every [`Stage`] ([`stage`]): a lock on the run folder
//!   for the whole run, Adam on the step schedule ([`schedule`]), the JSONL log with the
//!   stage's named terms and loss plots ([`log`]), validation, atomic checkpoints with
//!   checksums and exact resume ([`checkpoint`]), data-parallel gradients ([`parallel`]).
//! - [`trainer`]: [`train`], a configuration's stages chained in one run: DualPoseNet
//!   ([`pose_stage`]) and the second stage ([`iterative`]).
//! - [`predict`]: the one prediction pipeline (3-pass inference, implicit pose, refinement).
//! - [`evaluate`]: a checkpoint over a NOCS, YCB-Video or LineMOD test split.
//! - [`infer`]: poses, boxes and an overlay for one RGB-D frame.
//! - [`export`]: weights as safetensors.
//! - [`progress`]: how long tasks report (the binary draws bars; [`Quiet`] shows nothing).
//!
//! Every fallible function returns [`TrainError`], which names the file, key or value.
//!
//! # Training in code
//!
//! Train the small network for a few steps on a generated dataset (40 images, made on first
//! use), then evaluate the checkpoint on the generated test split:
//!
//! ```no_run
//! use std::path::Path;
//!
//! use burn::tensor::Device;
//! use dualpose_train::evaluate::{EvalRequest, evaluate};
//! use dualpose_train::{Config, Quiet, TrainOptions, train};
//!
//! # fn main() -> Result<(), dualpose_train::TrainError> {
//! let config = Config::parse(
//!     r#"
//!     [data]
//!     root = "data/tiny"
//!     cache_dir = "data/tiny-cache"
//!     batch_size = 4
//!     [data.synthesize]
//!     style = "camera"
//!     images = 40
//!     [[data.train]]
//!     list = "train_list.txt"
//!     pose_source = "labels"
//!     [data.test]
//!     detections = "segmentation_results/CAMERA25"
//!     [model]
//!     preset = "small"
//!     [optim]
//!     lr = 1e-3
//!     max_steps = 20
//!     [checkpoint]
//!     every = 10
//!     "#,
//!     &[],
//! )?;
//! let device = Device::flex();
//! let run = Path::new("runs/tiny");
//! // One device; several (`[Device::flex(), Device::flex()]`) train data-parallel.
//! let summary = train(&config, run, &[device.clone()], TrainOptions::default(), &Quiet)?;
//! println!("loss at step {}: {:.4}", summary.steps, summary.log[summary.log.len() - 1].loss);
//!
//! let request = EvalRequest {
//!     variants: true,
//!     limit: Some(5),
//!     ..EvalRequest::default()
//! };
//! let report = evaluate(&config, run, &device, &request, &Quiet)?;
//! println!("{}", report.summary);
//! # Ok(())
//! # }
//! ```
//!
//! The same steps run as a test in `tests/trainer.rs`.

#![deny(missing_docs)]

pub mod backend;
pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod error;
pub mod evaluate;
pub mod export;
pub mod infer;
pub mod iterative;
pub mod log;
pub mod memory;
pub mod parallel;
pub mod pose_stage;
pub mod predict;
pub mod prepare;
pub mod progress;
pub mod run;
pub mod schedule;
pub mod stage;
pub mod trainer;

pub use config::Config;
pub use error::{Result, TrainError};
pub use progress::{Progress, Quiet, Task};
pub use run::{Run, RunFolder, RunSettings, StageSummary, TrainOptions};
pub use stage::Stage;
pub use trainer::{TrainSummary, train};
