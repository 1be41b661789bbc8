//! Training, evaluation and inference of DualPoseNet and VI-Net (`[model] kind`):
//! everything the `dualpose` command runs, as a library. The face of the crate, in the order a user meets it (re-exported at the root):
//!
//! 1. **Configure**: [`Config::load`] / [`Config::parse`] read the TOML configuration with
//!    `--set` overrides ([`config`]); an error names the key ([`TrainError::Config`]).
//! 2. **Train**: [`train`] runs a configuration's stages (DualPoseNet, then its second stage,
//!    [`SecondStage`]; or VI-Net's two) in one locked run folder, with [`TrainOptions`] (resume, second stage
//!    only) and a [`Progress`] ([`Quiet`] shows nothing); it returns a [`TrainSummary`].
//! 3. **Load a checkpoint**: [`checkpoint::resolve`] finds it in a run folder,
//!    [`checkpoint::load_model`] loads it (checksums verified).
//! 4. **Predict**: [`Predictor`] runs the 3-pass inference, the implicit pose and refinement;
//!    [`infer_frame`] gives the poses, boxes and overlay of one RGB-D frame.
//! 5. **Evaluate**: [`evaluate()`] scores a checkpoint on the NOCS, YCB-Video or LineMOD test
//!    split of the configuration ([`EvalRequest`], [`EvalSummary`]).
//! 6. **Export**: [`export()`] writes the weights as safetensors, [`export::export_onnx`] the
//!    network as an ONNX graph.
//!
//! Underneath, for a new stage or a custom run: [`Stage`] (with [`StageFacts`], [`StageBatch`],
//! [`StepLoss`]) is what a stage owns and [`Run`] the one loop that trains any stage over its own
//! batch type: the run-folder lock, resume, Adam on its [`Schedule`] (step decay or warm-up and
//! cosine), the loader over the caches ([`CacheDataset`], [`prepare_all`]), the JSONL log with
//! the stage's named terms and its plots ([`plot_run`]), validation, atomic checkpoints
//! ([`checkpoint`]) and the stop rules; [`backend`] chooses a device by name.
//!
//! The crate's public modules are the eight a user reaches into: [`backend`], [`checkpoint`],
//! [`config`], [`evaluate`](mod@evaluate), [`export`](mod@export), [`infer`], [`predict`] and [`progress`]; the rest is
//! re-exported here.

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
#![warn(unnameable_types)]

pub mod backend;
pub(crate) mod batch;
pub(crate) mod check;
pub mod checkpoint;
pub mod config;
pub(crate) mod error;
pub mod evaluate;
pub mod export;
pub(crate) mod gradients;
pub mod infer;
pub(crate) mod iterative;
pub(crate) mod log;
pub(crate) mod parallel;
pub(crate) mod pose;
pub(crate) mod pose_stage;
pub mod predict;
pub(crate) mod prepare;
pub mod progress;
pub(crate) mod run;
pub(crate) mod schedule;
pub(crate) mod stage;
pub(crate) mod symmetries;
pub(crate) mod trainer;
pub(crate) mod vinet;

pub use batch::{CacheDataset, PoseBatcher, TrainingBatch};
pub use check::{SplitSelection, check_data};
pub use config::Config;
pub use error::{Context, Result, TrainError, describe_error};
pub use evaluate::{EvalRequest, EvalSummary, evaluate};
pub use export::export;
pub use gradients::{GradientReport, Residuals, TermGradient, term_gradients};
pub use infer::infer_frame;
pub use iterative::{FirstStageRef, IterativeState, SecondStage, load_refiner};
pub use log::{LogLine, Terms, plot_run};
pub use predict::Predictor;
pub use prepare::{PreparedCaches, prepare_all, verify_caches};
pub use progress::{Progress, Quiet, Task};
pub use run::{Run, RunFolder, RunSettings, StageSummary, TrainOptions};
pub use schedule::{Schedule, ScheduleKind, Shape};
pub use stage::{
    CheckpointHeader, Fresh, Logged, MakeBatch, Stage, StageBatch, StageFacts, StepLoss,
};
pub use trainer::{TrainSummary, train};
pub use vinet::estimate::VINetEstimator;
pub use vinet::predict::VINetRotation;
pub use vinet::ts::TsState;
pub use vinet::{NetworkState, VINetState, load_vinet};
