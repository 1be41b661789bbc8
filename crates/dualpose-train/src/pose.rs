//! What every model's predictor gives for an object (re-exported by [`crate::predict`], the
//! seam; a module of its own so that the models' predictors do not depend on the seam).

use dualpose_geometry::similarity::Similarity;

/// A pose with its unit-diagonal box extents.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    /// The similarity in the OpenCV camera frame (scale = the box diagonal).
    pub pose: Similarity,
    /// Box extents divided by their norm.
    pub scales: [f64; 3],
}
