//! Spherical-convolution core of dualpose: real spherical harmonics on the Driscoll-Healy grid,
//! dense and separated transforms, the zonal spectral convolution of Esteves et al. (as run by
//! DualPoseNet), per-channel PReLU and weighted average pooling.
//!
//! Maps are grid-major and channels-last: `[n_lon, n_colat, B, C]`. Use [`layout::from_batch_major`]
//! once at the network input to convert the loaders' `[B, n_lon, n_colat, C]`.

pub mod conv;
pub mod layout;
pub mod pool;
pub mod prelu;
pub mod tables;
pub mod transform;

pub use conv::{SphericalConv, SphericalConvConfig};
pub use pool::WeightedAveragePool;
pub use prelu::{ChannelPrelu, ChannelPreluConfig};
pub use transform::{SphereTransform, TransformKind};

/// Errors of the spherical layers and tables.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SphereError {
    /// The grid size is odd or below 4.
    #[error("spherical grid size {0} is invalid: it must be even and at least 4")]
    InvalidGrid(usize),
    /// The anchor count cannot be interpolated over the bandwidth.
    #[error(
        "{anchors} filter anchors cannot span bandwidth {bandwidth}: need 2 <= anchors <= bandwidth"
    )]
    InvalidAnchors {
        /// Effective number of anchors.
        anchors: usize,
        /// Bandwidth `L` of the layer.
        bandwidth: usize,
    },
    /// A channel count of zero.
    #[error("channel count must be positive (got {what} = 0)")]
    ZeroChannels {
        /// Which count.
        what: &'static str,
    },
    /// An unknown transform name.
    #[error("unknown spherical transform `{0}` (expected dense, separated or auto)")]
    UnknownTransform(String),
}
