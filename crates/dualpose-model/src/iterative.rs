//! DualPoseNet (Iterative): the second-stage refinement of a residual pose.
//!
//! The first stage gives a pose (rotation, translation, box diagonal d). The observed points
//! are mapped into that estimate's object frame and divided by d, `p' = R_c2o (p - t) / d`; if
//! the estimate were exact they would be the object's own (normalised) coordinates. The
//! [`ResidualRefiner`] reads them with the first stage's pose feature f and predicts the pose of
//! the object in the estimated frame, `(dR, dt)`, such that `p' = dR q + dt` for the object's
//! coordinates q. Composing it ([`compose`]) gives the new estimate, `R_c2o' = dR^T R_c2o` and
//! `t' = t + d R_c2o^T dt`; the refiner runs K times. A residual of the identity leaves the pose
//! as it is, and the output layers start at zero, so an untrained refiner is the identity.
//!
//! It is trained like DenseFusion's refiner, after the first stage, with the ADD distance
//! (ADD-S for symmetric objects) over the object's model points posed by the ground truth, or
//! over the observed points, whose true object coordinates follow from it ([`residual_loss`]).

use burn::nn::{Initializer, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_geometry::similarity::Similarity;
use serde::{Deserialize, Serialize};

use crate::ModelError;
use crate::encoder::{dense, dense_stack};
use crate::rotation::quaternion_to_matrix;

/// The sizes of the residual refiner.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResidualRefinerConfig {
    /// Width of the first stage's pose feature f.
    pub feature_dim: usize,
    /// Widths of the per-point layers (max-pooled after the last).
    pub point_widths: Vec<usize>,
    /// Widths of the layers after pooling, on `[pooled; W f]`.
    pub head_widths: Vec<usize>,
}

impl ResidualRefinerConfig {
    /// Checks the widths.
    pub fn check(&self) -> Result<(), ModelError> {
        let bad = |field, message: &str| {
            Err(ModelError::InvalidConfig {
                field,
                message: message.into(),
            })
        };
        if self.point_widths.is_empty() || self.point_widths.contains(&0) {
            return bad("point_widths", "needs at least one width, none of them 0");
        }
        if self.head_widths.is_empty() || self.head_widths.contains(&0) {
            return bad("head_widths", "needs at least one width, none of them 0");
        }
        if self.feature_dim == 0 {
            return bad("feature_dim", "must be at least 1");
        }
        Ok(())
    }

    /// Builds the refiner (output layers zero: the identity residual).
    pub fn init(&self, device: &Device) -> Result<ResidualRefiner, ModelError> {
        self.check()?;
        let (point, pooled) = dense_stack(3, &self.point_widths, device);
        let feature = dense(self.feature_dim, pooled, self.feature_dim, true, device);
        let (head, width) = dense_stack(2 * pooled, &self.head_widths, device);
        let zero = |d_out| {
            LinearConfig::new(width, d_out)
                .with_initializer(Initializer::Zeros)
                .init(device)
        };
        Ok(ResidualRefiner {
            point,
            feature,
            head,
            rotation: zero(4),
            translation: zero(3),
        })
    }

    /// Builds the refiner with its weights drawn from `seed` on the host
    /// ([`crate::model::init_on_host`]), so one seed gives one refiner on every backend.
    pub fn init_seeded(&self, seed: u64, device: &Device) -> Result<ResidualRefiner, ModelError> {
        crate::model::init_on_host(seed, device, |host| self.init(host))
    }
}

/// The second-stage network: a point network on the points in the estimated object frame,
/// conditioned on the first stage's feature, predicting the residual pose.
#[derive(Module, Debug)]
pub struct ResidualRefiner {
    /// Per-point layers (ReLU).
    pub point: Vec<Linear>,
    /// Projection of the pose feature f to the pooled width.
    pub feature: Linear,
    /// Layers after pooling (ReLU).
    pub head: Vec<Linear>,
    /// Quaternion (w, x, y, z) offset from the identity.
    pub rotation: Linear,
    /// Translation in units of the box diagonal.
    pub translation: Linear,
}

impl ResidualRefiner {
    /// Points `[B, N, 3]` in the estimated object frame (divided by the diagonal) and the pose
    /// feature `[B, D]` -> the residual rotation `[B, 3, 3]` and translation `[B, 3]`.
    pub fn forward(&self, points: Tensor<3>, feature: Tensor<2>) -> (Tensor<3>, Tensor<2>) {
        let [batch, n, _] = points.dims();
        let mut h = points.reshape([batch * n, 3]);
        for layer in &self.point {
            h = relu(layer.forward(h));
        }
        let width = h.dims()[1];
        // [B, N, W] -> [B, W]
        let pooled = h
            .reshape([batch, n, width])
            .max_dim(1)
            .reshape([batch, width]);
        let f = relu(self.feature.forward(feature));
        let mut z = Tensor::cat(vec![pooled, f], 1);
        for layer in &self.head {
            z = relu(layer.forward(z));
        }
        let device = z.device();
        let identity = Tensor::<1>::from_floats([1.0, 0.0, 0.0, 0.0], &device).reshape([1, 4]);
        let q = self.rotation.forward(z.clone()) + identity;
        (quaternion_to_matrix(q), self.translation.forward(z))
    }
}

/// Points `[B, N, 3]` (centred camera-side frame) in the estimated object frame divided by the
/// diagonal: `(p - t) R_c2o^T / d`, with `rotation` `[B, 3, 3]` (camera to object),
/// `translation` `[B, 3]` and `diagonal` `[B, 1]`.
pub fn to_object_frame(
    points: Tensor<3>,
    rotation: Tensor<3>,
    translation: Tensor<2>,
    diagonal: Tensor<2>,
) -> Tensor<3> {
    let [batch, _, _] = points.dims();
    let shifted = points - translation.reshape([batch, 1, 3]);
    shifted.matmul(rotation.swap_dims(1, 2)) / diagonal.reshape([batch, 1, 1])
}

/// The estimate after a residual: `R_c2o' = dR^T R_c2o`, `t' = t + d R_c2o^T dt`.
pub fn compose(
    rotation: Tensor<3>,
    translation: Tensor<2>,
    diagonal: Tensor<2>,
    delta_rotation: Tensor<3>,
    delta_translation: Tensor<2>,
) -> (Tensor<3>, Tensor<2>) {
    let [batch, _, _] = rotation.dims();
    let new_rotation = delta_rotation.swap_dims(1, 2).matmul(rotation.clone());
    // Row form: (R^T dt)^T = dt^T R.
    let moved = delta_translation
        .reshape([batch, 1, 3])
        .matmul(rotation)
        .reshape([batch, 3]);
    (new_rotation, translation + moved * diagonal)
}

/// The ADD (ADD-S where `symmetric[i]`) distance between the object coordinates `canonical`
/// `[B, M, 3]` moved by the residual and the same points where the truth puts them in the
/// estimated frame, `observed` `[B, M, 3]` (point i is coordinate i), averaged over points and
/// the batch ([`residual_distances`] averaged over the batch).
pub fn residual_loss(
    delta_rotation: Tensor<3>,
    delta_translation: Tensor<2>,
    canonical: Tensor<3>,
    observed: Tensor<3>,
    symmetric: &[bool],
) -> Tensor<1> {
    residual_distances(
        delta_rotation,
        delta_translation,
        canonical,
        observed,
        symmetric,
    )
    .mean()
}

/// Per instance `[B]`, the ADD (ADD-S where `symmetric[i]`) distance of [`residual_loss`],
/// averaged over points. `symmetric` has one flag per instance; ADD-S takes for each moved point the
/// nearest observed one. The points are the model's (DenseFusion) or the observed ones.
pub fn residual_distances(
    delta_rotation: Tensor<3>,
    delta_translation: Tensor<2>,
    canonical: Tensor<3>,
    observed: Tensor<3>,
    symmetric: &[bool],
) -> Tensor<1> {
    let [batch, m, _] = canonical.dims();
    let moved =
        canonical.matmul(delta_rotation.swap_dims(1, 2)) + delta_translation.reshape([batch, 1, 3]);
    // ADD-S's partner of each moved point of a symmetric instance, the nearest observed one,
    // found without gradient: the minimum's gradient flows through that pair alone. The other
    // instances keep their own points (ADD). The target carries no gradient.
    let mut target = observed.detach();
    let chosen: Vec<i64> = (0..batch as i64)
        .filter(|&b| symmetric.get(b as usize).copied().unwrap_or(false))
        .collect();
    if !chosen.is_empty() {
        let device = moved.device();
        let count = chosen.len();
        let rows = Tensor::<1, Int>::from_data(TensorData::new(chosen, [count]), &device);
        let sub_moved = moved.clone().detach().select(0, rows.clone());
        let sub_observed = target.clone().select(0, rows.clone());
        let nearest = nearest_indices(sub_moved, sub_observed.clone());
        let matched = sub_observed
            .clone()
            .gather(1, nearest.reshape([count, m, 1]).repeat_dim(2, 3));
        target = target.select_assign(
            0,
            rows,
            matched - sub_observed,
            burn::tensor::IndexingUpdateOp::Add,
        );
    }
    ((moved - target).powi_scalar(2).sum_dim(2) + 1e-12)
        .sqrt()
        .reshape([batch, m])
        .mean_dim(1)
        .reshape([batch])
}

/// For each of `a` `[B, M, 3]`, the index of the nearest of `b` `[B, K, 3]` (`[B, M]`).
fn nearest_indices(a: Tensor<3>, b: Tensor<3>) -> Tensor<2, Int> {
    let [batch, m, _] = a.dims();
    let k = b.dims()[1];
    let a2 = a.clone().powi_scalar(2).sum_dim(2);
    let b2 = b.clone().powi_scalar(2).sum_dim(2).reshape([batch, 1, k]);
    let cross = a.matmul(b.swap_dims(1, 2));
    (a2 + b2 - cross * 2.0).argmin(2).reshape([batch, m])
}

/// The host form of [`compose`] for a pose in the OpenCV camera frame (object to camera,
/// translation at the box centre, scale = the diagonal): `R' = R dR`, `t' = t + s R dt`.
pub fn compose_similarity(
    pose: &Similarity,
    delta_rotation: &Matrix3<f64>,
    delta_translation: &Vector3<f64>,
) -> Similarity {
    Similarity {
        scale: pose.scale,
        rotation: pose.rotation * delta_rotation,
        translation: pose.translation + pose.rotation * delta_translation * pose.scale,
    }
}

/// Observed points (OpenCV camera frame, metres) in the object frame of `pose`, divided by its
/// scale: `R^T (p - t) / s`.
pub fn similarity_object_frame(pose: &Similarity, points: &[Vector3<f64>]) -> Vec<[f32; 3]> {
    let inverse = pose.rotation.transpose() / pose.scale.max(1e-12);
    points
        .iter()
        .map(|p| {
            let q = inverse * (p - pose.translation);
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect()
}

/// Runs the refiner `iterations` times from `pose` on one object: `points` are its observed
/// points (OpenCV frame, metres) and `feature` `[1, D]` the first stage's pose feature of it,
/// on `device`.
pub fn refine_pose(
    refiner: &ResidualRefiner,
    pose: &Similarity,
    points: &[Vector3<f64>],
    feature: Tensor<2>,
    iterations: usize,
    device: &Device,
) -> Result<Similarity, ModelError> {
    if points.is_empty() {
        return Ok(*pose);
    }
    let mut current = *pose;
    for _ in 0..iterations {
        let local: Vec<f32> = similarity_object_frame(&current, points)
            .into_iter()
            .flatten()
            .collect();
        let input = Tensor::<3>::from_data(TensorData::new(local, [1, points.len(), 3]), device);
        let (dr, dt) = refiner.forward(input, feature.clone());
        let dr = dr
            .into_data()
            .try_to_vec_as::<f64>()
            .map_err(|e| ModelError::Shape(format!("reading the residual rotation: {e:?}")))?;
        let dt = dt
            .into_data()
            .try_to_vec_as::<f64>()
            .map_err(|e| ModelError::Shape(format!("reading the residual translation: {e:?}")))?;
        // p' is the same in the flipped training frame and the OpenCV frame, so is dR.
        let delta = Matrix3::from_row_slice(&dr);
        current = compose_similarity(&current, &delta, &Vector3::new(dt[0], dt[1], dt[2]));
    }
    Ok(current)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::{Adam, AdamSettings, Placement};
    use burn::optim::GradientsParams;
    use dualpose_geometry::rotation::{rot_x, rot_y, rot_z};

    fn config() -> ResidualRefinerConfig {
        ResidualRefinerConfig {
            feature_dim: 8,
            point_widths: vec![16, 32],
            head_widths: vec![32],
        }
    }

    fn matrix_tensor(m: &[Matrix3<f64>], device: &Device) -> Tensor<3> {
        let values: Vec<f32> = m
            .iter()
            .flat_map(|r| (0..9).map(move |k| r[(k / 3, k % 3)] as f32))
            .collect();
        Tensor::from_data(TensorData::new(values, [m.len(), 3, 3]), device)
    }

    fn vector_tensor(v: &[Vector3<f64>], device: &Device) -> Tensor<2> {
        let values: Vec<f32> = v
            .iter()
            .flat_map(|p| [p.x, p.y, p.z].map(|x| x as f32))
            .collect();
        Tensor::from_data(TensorData::new(values, [v.len(), 3]), device)
    }

    fn host(t: Tensor<3>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().expect("f32")
    }

    #[test]
    fn an_untrained_refiner_is_the_identity_residual() {
        let device = Device::flex();
        let refiner = config().init_seeded(3, &device).expect("refiner");
        let pose = Similarity {
            scale: 0.2,
            rotation: rot_y(0.4) * rot_x(-0.3),
            translation: Vector3::new(0.05, -0.02, 0.8),
        };
        let points: Vec<Vector3<f64>> = (0..50)
            .map(|k| {
                pose.translation + Vector3::new(0.01 * (k % 7) as f64, 0.003 * k as f64, -0.02)
            })
            .collect();
        let feature = Tensor::<2>::full([1, 8], 0.5, &device);
        let refined = refine_pose(&refiner, &pose, &points, feature, 2, &device).expect("refine");
        assert!((refined.rotation - pose.rotation).norm() < 1e-6);
        assert!((refined.translation - pose.translation).norm() < 1e-7);
        assert_eq!(refined.scale, pose.scale);
        // The tensor composition with the identity residual leaves the estimate as it is.
        let r = matrix_tensor(&[rot_z(0.3)], &device);
        let t = vector_tensor(&[Vector3::new(0.1, 0.2, 0.3)], &device);
        let d = Tensor::<2>::from_floats([[0.25]], &device);
        let eye = matrix_tensor(&[Matrix3::identity()], &device);
        let (r2, t2) = compose(r.clone(), t.clone(), d, eye, Tensor::zeros([1, 3], &device));
        let diff =
            (r2 - r).abs().max().into_scalar::<f32>() + (t2 - t).abs().max().into_scalar::<f32>();
        assert!(diff < 1e-7, "{diff}");
    }

    #[test]
    fn composing_the_true_residual_recovers_the_pose() {
        let device = Device::flex();
        // Camera-to-object rotations and translations of the truth and of an estimate.
        let (r_gt, t_gt) = (rot_y(0.9) * rot_x(0.2), Vector3::new(0.01, -0.03, 0.02));
        let (r_est, t_est) = (rot_y(0.7) * rot_z(-0.15), Vector3::new(0.03, -0.01, 0.0));
        let d = 0.3;
        // p' = dR q + dt with dR = R_est R_gt^T, dt = R_est (t_gt - t_est) / d.
        let dr = r_est * r_gt.transpose();
        let dt = r_est * (t_gt - t_est) / d;
        let (r_new, t_new) = compose(
            matrix_tensor(&[r_est], &device),
            vector_tensor(&[t_est], &device),
            Tensor::from_floats([[d as f32]], &device),
            matrix_tensor(&[dr], &device),
            vector_tensor(&[dt], &device),
        );
        let want_r = host(matrix_tensor(&[r_gt], &device));
        let got_r = host(r_new);
        assert!(
            want_r.iter().zip(&got_r).all(|(a, b)| (a - b).abs() < 1e-5),
            "{got_r:?}"
        );
        let got_t = t_new.into_data().try_to_vec::<f32>().expect("t");
        for k in 0..3 {
            assert!((f64::from(got_t[k]) - t_gt[k]).abs() < 1e-6);
        }
        // The same residual in the camera frame: the object-to-camera pose of the estimate
        // composed with it is the truth's.
        let est = Similarity {
            scale: d,
            rotation: r_est.transpose(),
            translation: t_est,
        };
        let truth = compose_similarity(&est, &dr, &dt);
        assert!((truth.rotation - r_gt.transpose()).norm() < 1e-12);
        assert!((truth.translation - t_gt).norm() < 1e-12);
        // The true residual has (almost) zero loss, the identity does not.
        let points: Vec<Vector3<f64>> = (0..40)
            .map(|k| {
                let a = k as f64 * 0.37;
                Vector3::new(0.05 * a.cos(), 0.04 * a.sin(), 0.03 * (k % 5) as f64 - 0.06)
            })
            .collect();
        let p = Tensor::<3>::from_data(
            TensorData::new(
                points
                    .iter()
                    .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
                    .collect::<Vec<_>>(),
                [1, 40, 3],
            ),
            &device,
        );
        let dd = Tensor::<2>::from_floats([[d as f32]], &device);
        let q = to_object_frame(
            p.clone(),
            matrix_tensor(&[r_gt], &device),
            vector_tensor(&[t_gt], &device),
            dd.clone(),
        );
        let observed = to_object_frame(
            p,
            matrix_tensor(&[r_est], &device),
            vector_tensor(&[t_est], &device),
            dd,
        );
        let none = [false];
        let exact = residual_loss(
            matrix_tensor(&[dr], &device),
            vector_tensor(&[dt], &device),
            q.clone(),
            observed.clone(),
            &none,
        );
        let identity = residual_loss(
            matrix_tensor(&[Matrix3::identity()], &device),
            Tensor::zeros([1, 3], &device),
            q,
            observed,
            &none,
        );
        assert!(exact.into_scalar::<f32>() < 1e-4);
        assert!(identity.into_scalar::<f32>() > 0.05);
    }

    /// The rows of `points` as a `[1, M, 3]` tensor.
    fn cloud(points: &[Vector3<f64>], device: &Device) -> Tensor<3> {
        let values: Vec<f32> = points
            .iter()
            .flat_map(|p| [p.x, p.y, p.z].map(|v| v as f32))
            .collect();
        Tensor::from_data(TensorData::new(values, [1, points.len(), 3]), device)
    }

    #[test]
    fn a_symmetry_equivalent_residual_costs_nothing_on_model_points_only() {
        let device = Device::flex();
        // A model symmetric under the half turn S about z (each point with its turned twin),
        // with an exact estimate: the refiner's residual S is another correct answer.
        let half: Vec<Vector3<f64>> = (0..60)
            .map(|k| {
                let a = k as f64 * 0.41;
                Vector3::new(
                    0.2 + 0.1 * a.cos(),
                    0.15 * a.sin(),
                    0.01 * (k % 9) as f64 - 0.04,
                )
            })
            .collect();
        let s = rot_z(std::f64::consts::PI);
        let model: Vec<Vector3<f64>> = half.iter().flat_map(|p| [*p, s * p]).collect();
        let residual = matrix_tensor(&[s], &device);
        let zero = Tensor::<2>::zeros([1, 3], &device);
        let symmetric = [true];
        let loss = |points: &[Vector3<f64>]| {
            let p = cloud(points, &device);
            residual_loss(residual.clone(), zero.clone(), p.clone(), p, &symmetric)
                .into_scalar::<f32>()
        };
        assert!(loss(&model) < 1e-5, "model points: {}", loss(&model));
        // The observed patch (one side, x > 0) turned by S lands where nothing was observed.
        assert!(loss(&half) > 0.15, "observed points: {}", loss(&half));
    }

    #[test]
    fn the_residual_loss_decreases_on_a_fixed_set() {
        let device = Device::flex().autodiff();
        let mut refiner = config().init_seeded(5, &device).expect("refiner");
        // Eight objects: a fixed point cloud seen under eight estimates that are off by known
        // rotations and shifts; the refiner must learn to undo them.
        let cloud: Vec<[f32; 3]> = (0..64)
            .map(|k| {
                let a = k as f32 * 0.61;
                [
                    0.4 * a.cos(),
                    0.25 * a.sin(),
                    0.2 * ((k % 8) as f32 / 4.0 - 1.0),
                ]
            })
            .collect();
        let mut q: Vec<f32> = Vec::new();
        let mut observed: Vec<f32> = Vec::new();
        for b in 0..8 {
            let dr = rot_y(0.15 * (b as f64 - 3.5)) * rot_x(0.05 * b as f64);
            let dt = Vector3::new(0.02 * b as f64, -0.01, 0.015);
            for c in &cloud {
                let v = Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
                let o = dr * v + dt;
                q.extend(c);
                observed.extend([o.x as f32, o.y as f32, o.z as f32]);
            }
        }
        let q = Tensor::<3>::from_data(TensorData::new(q, [8, 64, 3]), &device);
        let observed = Tensor::<3>::from_data(TensorData::new(observed, [8, 64, 3]), &device);
        let feature = Tensor::<2>::ones([8, 8], &device);
        let symmetric = [false, false, false, false, false, false, true, true];
        let mut adam = Adam::new(AdamSettings::default(), Placement::Auto, &device);
        let mut losses = Vec::new();
        for _ in 0..80 {
            let (dr, dt) = refiner.forward(observed.clone(), feature.clone());
            let loss = residual_loss(dr, dt, q.clone(), observed.clone(), &symmetric);
            losses.push(loss.clone().into_scalar::<f32>());
            let grads = GradientsParams::from_grads(loss.backward(), &refiner);
            refiner = adam.step(3e-3, refiner, grads).expect("step");
        }
        let (first, last) = (losses[0], losses[losses.len() - 1]);
        assert!(last < 0.5 * first, "loss {first} -> {last}");
    }
}
