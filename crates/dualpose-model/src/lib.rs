//! DualPoseNet (Lin et al., ICCV 2021) in Burn.
//!
//! - [`config`]: [`DualPoseNetConfig`], every size of the network in one struct (the paper
//!   configuration is the default, [`DualPoseNetConfig::small`] a CPU-sized one).
//! - [`encoder`]: the pose encoder Phi (two spherical streams, Spherical Fusion, multi-scale
//!   aggregation), plus the ablation encoders of the paper's Table 1.
//! - [`decoder`]: the explicit decoder (quaternion, translation, size) and the implicit decoder
//!   (canonical coordinates per point, first layer hoisted per instance).
//! - [`model`]: [`DualPoseNet`], its input and output.
//! - [`rotation`]: batched, differentiable quaternion (w, x, y, z) <-> rotation matrix.
//! - [`loss`]: the training loss (Huber or the paper's L2) and the refinement loss.
//! - [`symmetric_loss`]: the training loss that cannot see a symmetric object's twist (an axis
//!   compared as the camera sees it; the minimum over a finite group).
//! - [`optim`]: Adam on the host (fused, for CPU backends) or on the device (a Burn optimiser of
//!   tensor operations, for GPU backends), one update and one saved format for both.
//! - [`refine`]: test-time refinement of pose consistency (encoder only, decoders frozen).
//! - [`infer`]: the official 3-pass outlier-filtered inference on one observed instance.
//! - [`iterative`]: DualPoseNet (Iterative), the second-stage residual pose refiner.
//! - [`vinet`]: VI-Net (ICCV 2023), the rotation network on the same spherical maps: its
//!   spherical FPN, V-branch and I-branch, targets and loss.
//!
//! Spherical maps are grid-major, `[n_lon, n_colat, B, C]` (see `dualpose_sphere`).

pub mod config;
pub mod decoder;
pub mod encoder;
pub mod infer;
pub mod iterative;
pub mod loss;
pub mod model;
pub mod optim;
pub mod refine;
pub mod rotation;
pub mod symmetric_loss;
pub mod vinet;

pub use config::{DualPoseNetConfig, EncoderVariant, FusionReduce, ObjectInput};
pub use model::{DualPoseNet, PoseInput, PoseOutput, init_for_loading};
pub use vinet::{VINet, VINetConfig};

/// Errors of the model crate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// A configuration value is inconsistent; names the field.
    #[error("invalid model configuration: {field}: {message}")]
    InvalidConfig {
        /// The offending field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A spherical layer could not be built.
    #[error(transparent)]
    Sphere(#[from] dualpose_sphere::SphereError),
    /// An input tensor has the wrong shape.
    #[error("input shape: {0}")]
    Shape(String),
    /// Saved optimizer state could not be decoded.
    #[error("optimizer state: {0}")]
    OptimizerState(String),
    /// Refinement needs the implicit decoder.
    #[error("refinement needs the implicit decoder (the configuration has implicit = false)")]
    NoImplicitDecoder,
    /// The network takes the object index and an instance has none, or one out of its range.
    #[error("object input: {0}")]
    Object(String),
}
