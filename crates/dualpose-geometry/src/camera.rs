//! Pinhole intrinsics and back-projection.

use nalgebra::Vector3;

/// A point from the OpenCV camera frame to the flipped frame of NOCS and DualPoseNet (x and y
/// negated, a half turn about z), and back: the flip is its own inverse. Poses change frame
/// with [`crate::similarity::Similarity::flipped`] (the same half turn).
pub fn flip(p: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(-p.x, -p.y, p.z)
}

/// Pinhole camera intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x (columns).
    pub fx: f64,
    /// Focal length along y (rows).
    pub fy: f64,
    /// Principal point column.
    pub cx: f64,
    /// Principal point row.
    pub cy: f64,
}

impl std::str::FromStr for Intrinsics {
    type Err = String;

    /// `fx,fy,cx,cy` in pixels (finite, positive focal lengths), as `dualpose infer
    /// --intrinsics` takes them.
    fn from_str(text: &str) -> Result<Self, String> {
        let v: Vec<f64> = text
            .split(',')
            .map(|t| {
                t.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("`{t}` is not a number"))
            })
            .collect::<Result<_, _>>()?;
        let [fx, fy, cx, cy] = v[..] else {
            return Err(format!("expected fx,fy,cx,cy (4 numbers), got {}", v.len()));
        };
        let k = Intrinsics { fx, fy, cx, cy };
        if !k.is_valid() {
            return Err(format!(
                "invalid intrinsics {text} (finite, positive focal lengths)"
            ));
        }
        Ok(k)
    }
}

impl Intrinsics {
    /// Back-projects pixel (column `u`, row `v`) at depth `z` into the OpenCV camera frame
    /// (x right, y down, z forward), in the unit of `z`.
    pub fn backproject(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// Back-projection into the flipped frame (x and y negated), as NOCS and DualPoseNet do.
    pub fn backproject_flipped(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        flip(&self.backproject(u, v, z))
    }

    /// Projects an OpenCV-frame point to (column, row); `None` behind or on the camera plane.
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Checks that all values are finite and the focal lengths positive.
    pub fn is_valid(&self) -> bool {
        [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite())
            && self.fx > 0.0
            && self.fy > 0.0
    }
}
