//! Geometry for DualPoseNet, with no Burn dependency.
//!
//! - [`datasets`]: the dataset catalogue ([`datasets::Dataset`]): the one home of the NOCS,
//!   YCB-Video and LineMOD facts (labels and names, symmetric ones, cameras, improper models).
//! - [`rotation`]: rotation matrices, the (w, x, y, z) quaternion convention of the official training
//!   targets, and the symmetric canonicalisation about the object y axis.
//! - [`similarity`]: similarity transforms `sRT` (NOCS 4x4 poses) and the x/y flip between the
//!   OpenCV camera frame and the flipped frame the network works in.
//! - [`camera`]: pinhole intrinsics and back-projection.
//! - [`umeyama`]: Umeyama similarity alignment and its RANSAC variant.
//! - [`iou`]: box corners and NOCS 3D IoU (`legacy` and `fixed`), with the symmetric maximum.
//! - [`pca`]: the principal-axes box of a point cloud (the non-learned pose baseline).
//! - [`symmetry`]: the rotational symmetry of a model, found from its points, and the canonical
//!   training rotation it gives.
//! - [`spherical`]: distance and colour maps of a centred point cloud on the Driscoll-Healy grid.
//! - [`neighbourhood`]: PointNet++'s farthest-point sampling, ball query and three nearest
//!   neighbours (`f32`, as their CUDA kernels).
//!
//! All arithmetic is `f64` except [`neighbourhood`]'s; `nalgebra` is re-exported so that callers use the same version.

pub mod camera;
pub mod datasets;
pub mod iou;
pub mod neighbourhood;
pub mod pca;
pub mod rotation;
pub mod similarity;
pub mod spherical;
pub mod symmetry;
pub mod umeyama;

pub use nalgebra;

/// Errors of the geometry routines.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum GeometryError {
    /// A 4x4 pose whose last row is not exactly `[0, 0, 0, 1]`.
    #[error("pose matrix last row is {row:?}, expected exactly [0, 0, 0, 1]")]
    NotHomogeneous {
        /// The offending last row.
        row: [f64; 4],
    },
    /// A linear part whose determinant is not positive, so no scale `cbrt(det)` exists.
    #[error("pose matrix has non-positive determinant {det} in its linear part")]
    NonPositiveDeterminant {
        /// The determinant of the 3x3 block.
        det: f64,
    },
    /// A value that must be finite was not.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// What held the value.
        what: &'static str,
    },
    /// Two point sets that must correspond have different lengths.
    #[error("point sets differ in length: {source_len} source points, {target_len} target points")]
    LengthMismatch {
        /// Source length.
        source_len: usize,
        /// Target length.
        target_len: usize,
    },
    /// Too few points for the requested operation.
    #[error("need at least {needed} points, got {got}")]
    TooFewPoints {
        /// Minimum required.
        needed: usize,
        /// Number given.
        got: usize,
    },
    /// The source points have zero spread, so the similarity is undetermined.
    #[error("degenerate point set: the source points have zero variance")]
    Degenerate,
}
