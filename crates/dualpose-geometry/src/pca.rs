//! The non-learned pose baseline of `dualpose eval --baseline pca`: the box of a point cloud
//! along its principal axes.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::similarity::Similarity;

/// The non-learned baseline: translation = box centre along the PCA axes of the points (OpenCV
/// frame), rotation = the PCA axes (largest variance as y, the object up axis of most classes),
/// size = the extents along them.
pub fn pca_pose(points: &[Vector3<f64>]) -> Option<(Similarity, [f64; 3])> {
    if points.len() < 4 {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    // Columns x, y, z = second, first and third principal axes.
    let y = eig.eigenvectors.column(order[0]).into_owned();
    let x = eig.eigenvectors.column(order[1]).into_owned();
    let z = x.cross(&y);
    let rotation = Matrix3::from_columns(&[x, y, z]);
    let local: Vec<Vector3<f64>> = points
        .iter()
        .map(|p| rotation.transpose() * (p - mean))
        .collect();
    let (lo, hi) = local.iter().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(p), hi.sup(p)),
    );
    let extents = hi - lo;
    let diagonal = extents.norm();
    if !(diagonal > 0.0 && diagonal.is_finite()) {
        return None;
    }
    let centre = mean + rotation * ((lo + hi) / 2.0);
    let scales = [
        extents.x / diagonal,
        extents.y / diagonal,
        extents.z / diagonal,
    ];
    Some((
        Similarity {
            scale: diagonal,
            rotation,
            translation: centre,
        },
        scales,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_axis_aligned_box_gives_its_centre_extents_and_axes() {
        // A 0.4 x 0.2 x 0.1 box of points centred at (1, 2, 3): y is the longest axis.
        let mut points = Vec::new();
        for i in 0..=8 {
            for j in 0..=8 {
                for k in 0..=8 {
                    let (x, y, z) = (i as f64 / 8.0, j as f64 / 8.0, k as f64 / 8.0);
                    points.push(Vector3::new(
                        1.0 + 0.2 * (x - 0.5),
                        2.0 + 0.4 * (y - 0.5),
                        3.0 + 0.1 * (z - 0.5),
                    ));
                }
            }
        }
        let (pose, scales) = pca_pose(&points).expect("a box");
        let diagonal = (0.04f64 + 0.16 + 0.01).sqrt();
        assert!((pose.scale - diagonal).abs() < 1e-9);
        assert!((pose.translation - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-9);
        let expected = [0.2 / diagonal, 0.4 / diagonal, 0.1 / diagonal];
        for (s, e) in scales.iter().zip(expected) {
            assert!((s - e).abs() < 1e-9, "{scales:?}");
        }
        // Column y (the largest variance) is the world y axis, up to sign; a proper rotation.
        assert!(pose.rotation.column(1).y.abs() > 1.0 - 1e-9);
        assert!((pose.rotation.determinant() - 1.0).abs() < 1e-9);
        assert!(pca_pose(&points[..3]).is_none(), "too few points");
        assert!(pca_pose(&[Vector3::zeros(); 10]).is_none(), "degenerate");
    }
}
