//! Training, evaluation and inference of DualPoseNet and VI-Net (`[model] kind`, [`vinet`]):
//! everything the `dualpose` command runs, as a library. The face of the crate, in the order a user meets it (re-exported at the root):
//!
//! 1. **Configure**: [`Config::load`] / [`Config::parse`] read the TOML configuration with
//!    `--set` overrides ([`config`]); an error names the key ([`TrainError::Config`]).
//! 2. **Train**: [`train`] runs a configuration's stages (DualPoseNet, then the second stage of
//!    [`iterative`]) in one locked run folder, with [`TrainOptions`] (resume, second stage
//!    only) and a [`Progress`] ([`Quiet`] shows nothing); it returns a [`TrainSummary`].
//! 3. **Load a checkpoint**: [`checkpoint::resolve`] finds it in a run folder,
//!    [`checkpoint::load_model`] loads it (checksums verified).
//! 4. **Predict**: [`Predictor`] runs the 3-pass inference, the implicit pose and refinement;
//!    [`infer_frame`] gives the poses, boxes and overlay of one RGB-D frame.
//! 5. **Evaluate**: [`evaluate`] scores a checkpoint on the NOCS, YCB-Video or LineMOD test
//!    split of the configuration ([`EvalRequest`], [`EvalSummary`]).
//! 6. **Export**: [`export`] writes the weights as safetensors.
//!
//! Underneath, for a new stage or a custom run: [`Stage`] ([`stage`]) is what a stage owns and
//! [`Run`] ([`run`]) the one loop that trains any stage over its own batch type: the run-folder
//! lock, resume, Adam on its schedule ([`schedule`]: step decay or warm-up and cosine), the
//! loader over the caches ([`batch`], [`prepare`]), the JSONL log with the stage's named terms
//! and its plots ([`log`]), validation, atomic
//! checkpoints ([`checkpoint`]) and the stop rules; [`backend`] chooses a device by name.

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
//! use dualpose_train::{Config, EvalRequest, Quiet, TrainOptions, evaluate, train};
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
pub mod check;
pub mod checkpoint;
pub mod config;
pub mod error;
pub mod evaluate;
pub mod export;
pub mod gradients;
pub mod infer;
pub mod iterative;
pub mod log;
pub(crate) mod parallel;
pub mod pose_stage;
pub mod predict;
pub mod prepare;
pub mod progress;
pub mod run;
pub mod schedule;
pub mod stage;
pub mod trainer;
pub mod vinet;

pub use check::{SplitSelection, check_data};
pub use config::Config;
pub use error::{Result, TrainError};
pub use evaluate::{EvalRequest, EvalSummary, evaluate};
pub use export::export;
pub use infer::infer_frame;
pub use predict::Predictor;
pub use progress::{Progress, Quiet, Task};
pub use run::{Run, RunFolder, RunSettings, StageSummary, TrainOptions};
pub use stage::Stage;
pub use trainer::{TrainSummary, train};
