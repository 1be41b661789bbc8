//! The training loss of symmetric objects without a chosen representative (`optim.symmetry =
//! "invariant"`).
//!
//! The default targets of a symmetric object are one representative of its equivalent
//! rotations ([`dualpose_geometry::symmetry::Symmetry::canonicalise`]), and a representative
//! jumps where the choice flips (a finite group's "closest to the identity" at ±90° of yaw). Here
//! the loss itself cannot tell equivalent rotations apart:
//! - a **continuous symmetry** about an axis `a` (object frame): the rotation term compares the
//!   axis as the camera sees it (`e_a^T R`, the axis row of the camera-to-object rotation), and
//!   the implicit term compares each canonical point's cylinder coordinates about the axis
//!   (`(c . e_a, |c - (c . e_a) e_a|)`); every twist of the truth costs nothing;
//! - a **finite group**: the rotation and implicit terms of every group element's target
//!   `S R*` are computed and the instance's loss is the smallest (`rotation + lambda *
//!   implicit` over the group).
//!
//! An instance without a symmetry has its usual terms, so a batch of them has the loss of
//! [`crate::loss::training_loss`] (up to the order of the float sums).

use burn::prelude::*;
use dualpose_geometry::rotation::{matrix_to_quat_wxyz, quat_wxyz_to_matrix};
use dualpose_geometry::symmetry::Symmetry;
use serde::{Deserialize, Serialize};

use crate::loss::{Loss, LossTerms, PoseTargets, canonical_from_pose, distance, row_distance};
use crate::model::PoseOutput;
use crate::rotation::quaternion_to_matrix;

/// How the first stage's loss treats symmetric objects (`optim.symmetry`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SymmetryLoss {
    /// The usual loss on canonicalised targets (one representative per class of equivalent
    /// rotations), as DualPoseNet trains on NOCS.
    #[default]
    Canonical,
    /// [`invariant_training_loss`]: blind to a continuous symmetry's twist, the minimum over a
    /// finite group.
    Invariant,
}

/// The symmetry of each instance of a batch, as the invariant loss reads it.
#[derive(Debug, Clone)]
pub struct SymmetryTargets {
    /// `[B, G, 4]`: the target quaternion `S q*` of each rotation `S` of the instance's finite
    /// group, with both signs, then its own target repeated up to `G` (`G` times for an
    /// instance without a finite group).
    pub candidates: Tensor<3>,
    /// `[B, 3]`: the one-hot symmetry axis (object frame) of an instance with a continuous
    /// symmetry, zeros for the others.
    pub axis: Tensor<2>,
}

impl SymmetryTargets {
    /// The targets of instances with the target quaternions `quaternions` (w, x, y, z of the
    /// camera-to-object rotation) and symmetries `symmetries`, with at least `groups`
    /// candidates each (more where an instance's group needs them: [`candidates_of`]).
    pub fn new(
        quaternions: &[[f32; 4]],
        symmetries: &[&Symmetry],
        groups: usize,
        device: &Device,
    ) -> Self {
        let batch = quaternions.len();
        let groups = symmetries
            .iter()
            .map(|s| candidates_of(s))
            .fold(groups.max(1), usize::max);
        let mut candidates = Vec::with_capacity(batch * groups * 4);
        let mut axis = vec![0.0f32; batch * 3];
        for (i, (q, symmetry)) in quaternions.iter().zip(symmetries).enumerate() {
            let truth = quat_wxyz_to_matrix(q.map(f64::from));
            // Both signs of each element's quaternion: q and -q are one rotation.
            let mut rows: Vec<[f32; 4]> = match symmetry {
                Symmetry::Discrete { .. } => symmetry
                    .rotations()
                    .iter()
                    .map(|s| matrix_to_quat_wxyz(&(s * truth)).map(|v| v as f32))
                    .flat_map(|q| [q, q.map(|v| -v)])
                    .collect(),
                _ => Vec::new(),
            };
            rows.resize(groups, *q);
            candidates.extend(rows.into_iter().flatten());
            if let Symmetry::Axis { axis: a } = symmetry {
                axis[3 * i + (*a).min(2)] = 1.0;
            }
        }
        Self {
            candidates: Tensor::from_data(TensorData::new(candidates, [batch, groups, 4]), device),
            axis: Tensor::from_data(TensorData::new(axis, [batch, 3]), device),
        }
    }

    /// The targets on `device`.
    pub fn to_device(self, device: &Device) -> Self {
        Self {
            candidates: self.candidates.to_device(device),
            axis: self.axis.to_device(device),
        }
    }

    /// Instances `at..at + size`.
    pub fn narrow(&self, at: usize, size: usize) -> Self {
        Self {
            candidates: self.candidates.clone().narrow(0, at, size),
            axis: self.axis.clone().narrow(0, at, size),
        }
    }
}

/// The candidate targets a symmetry needs: both signs of each rotation of a finite group, else 1.
pub fn candidates_of(symmetry: &Symmetry) -> usize {
    match symmetry {
        Symmetry::Discrete { rotations } => 2 * rotations.len().max(1),
        _ => 1,
    }
}

/// Mean over points of [`row_distance`] of canonical points `[B, N, C]`: `[B, 1]`.
fn point_distance(loss: Loss, a: Tensor<3>, b: Tensor<3>) -> Tensor<2> {
    let [batch, _, _] = a.dims();
    row_distance(loss, a, b).mean_dim(1).reshape([batch, 1])
}

/// Cylinder coordinates `[B, N, 2]` of points `[B, N, 3]` about the one-hot axes `[B, 3]`:
/// the coordinate along the axis and the distance from it.
fn cylinder(points: Tensor<3>, axis: Tensor<2>) -> Tensor<3> {
    let along = points.clone().matmul(axis.unsqueeze_dim::<3>(2)); // [B, N, 1]
    let radial = (points.powi_scalar(2).sum_dim(2) - along.clone().powi_scalar(2))
        .clamp_min(0.0)
        .add_scalar(1e-12)
        .sqrt();
    Tensor::cat(vec![along, radial], 2)
}

/// The rotation and implicit terms `[B, 1]` of the instances with a continuous symmetry
/// (meaningful where `axis` has a one; the implicit term zero without canonical points).
fn axis_terms(
    output: &PoseOutput,
    targets: &PoseTargets,
    implied: Option<Tensor<3>>,
    axis: Tensor<2>,
    loss: Loss,
) -> (Tensor<2>, Tensor<2>) {
    let [batch, _] = axis.dims();
    let row = |q: Tensor<2>| {
        axis.clone()
            .unsqueeze_dim::<3>(1)
            .matmul(quaternion_to_matrix(q))
            .reshape([batch, 3])
    };
    let rotation = row_distance(
        loss,
        row(output.quaternion.clone()),
        row(targets.quaternion.clone()),
    );
    let implicit = match (&output.canonical, implied) {
        (Some(canonical), Some(target)) => point_distance(
            loss,
            cylinder(canonical.clone(), axis.clone()),
            cylinder(target, axis),
        ),
        _ => rotation.zeros_like(),
    };
    (rotation, implicit)
}

/// The rotation and implicit terms `[B, 1]` of each instance at the best element of its finite
/// group (the smallest `rotation + lambda * implicit`; the element is chosen without gradient).
fn group_terms(
    output: &PoseOutput,
    targets: &PoseTargets,
    symmetry: &SymmetryTargets,
    points: &Tensor<3>,
    loss: Loss,
    lambda: f64,
) -> (Tensor<2>, Tensor<2>) {
    let [batch, groups, _] = symmetry.candidates.dims();
    let mut rotations = Vec::with_capacity(groups);
    let mut implicits = Vec::with_capacity(groups);
    for g in 0..groups {
        let candidate = symmetry
            .candidates
            .clone()
            .narrow(1, g, 1)
            .reshape([batch, 4]);
        let rotation = row_distance(loss, output.quaternion.clone(), candidate.clone());
        let implicit = match &output.canonical {
            Some(canonical) => {
                let target = canonical_from_pose(
                    points.clone(),
                    candidate,
                    targets.translation.clone(),
                    targets.size.clone(),
                );
                point_distance(loss, canonical.clone(), target)
            }
            None => rotation.zeros_like(),
        };
        rotations.push(rotation);
        implicits.push(implicit);
    }
    let rotations = Tensor::cat(rotations, 1); // [B, G]
    let implicits = Tensor::cat(implicits, 1); // [B, G]
    let total = (rotations.clone() + implicits.clone() * lambda).detach();
    let best = total.clone().min_dim(1); // [B, 1]
    let chosen = total.lower_equal(best.expand([batch, groups])).float();
    let chosen = chosen.clone() / chosen.sum_dim(1); // ties share
    (
        (rotations * chosen.clone()).sum_dim(1),
        (implicits * chosen).sum_dim(1),
    )
}

/// `L_exp + lambda * L_im` of a batch with the symmetry of each instance in `symmetry` (see the
/// module docs): the translation and size terms as [`crate::loss::training_loss`]'s, the
/// rotation and implicit terms blind to each instance's symmetry.
pub fn invariant_training_loss(
    output: &PoseOutput,
    targets: &PoseTargets,
    symmetry: &SymmetryTargets,
    points: Tensor<3>,
    loss: Loss,
    lambda: f64,
) -> LossTerms {
    let implied = output.canonical.as_ref().map(|_| {
        canonical_from_pose(
            points.clone(),
            targets.quaternion.clone(),
            targets.translation.clone(),
            targets.size.clone(),
        )
    });
    let on_axis = symmetry.axis.clone().sum_dim(1); // [B, 1]: 1 for a continuous symmetry
    let (axis_rotation, axis_implicit) =
        axis_terms(output, targets, implied, symmetry.axis.clone(), loss);
    let (group_rotation, group_implicit) =
        group_terms(output, targets, symmetry, &points, loss, lambda);
    let off_axis = on_axis.ones_like() - on_axis.clone();
    let rotation = (axis_rotation * on_axis.clone() + group_rotation * off_axis.clone()).mean();
    let implicit = (axis_implicit * on_axis + group_implicit * off_axis).mean();
    let explicit = rotation
        + distance(
            loss,
            output.translation.clone(),
            targets.translation.clone(),
        )
        + distance(loss, output.size.clone(), targets.size.clone());
    let implicit = match output.canonical {
        Some(_) => implicit,
        None => explicit.zeros_like(),
    };
    LossTerms {
        total: explicit.clone() + implicit.clone() * lambda,
        explicit,
        implicit,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::training_loss;
    use dualpose_geometry::nalgebra::{Matrix3, Vector3};
    use dualpose_geometry::rotation::{rot_x, rot_y, rot_z};

    fn tensor<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
        Tensor::from_data(TensorData::new(values, shape), device)
    }

    /// Eight centred points (metres) and a pose's translation and size.
    const POINTS: [[f64; 3]; 8] = [
        [0.03, 0.01, -0.02],
        [-0.04, 0.02, 0.01],
        [0.01, -0.05, 0.03],
        [0.02, 0.04, 0.02],
        [-0.01, -0.02, -0.04],
        [0.05, 0.0, 0.01],
        [-0.03, 0.03, -0.01],
        [0.0, -0.01, 0.05],
    ];
    const TRANSLATION: [f32; 3] = [0.004, -0.002, 0.001];
    const SIZE: [f32; 3] = [0.12, 0.03, 0.12];

    /// The output a network would give for the camera-to-object rotation `r`: its quaternion,
    /// the true translation and size, and the canonical points `r (p - t) / |s|`.
    fn output_for(r: &Matrix3<f64>, device: &Device) -> PoseOutput {
        let t = Vector3::from(TRANSLATION.map(f64::from));
        let norm = SIZE.iter().map(|s| f64::from(s * s)).sum::<f64>().sqrt();
        let canonical: Vec<f32> = POINTS
            .iter()
            .flat_map(|p| {
                let c = r * (Vector3::from(*p) - t) / norm;
                [c.x as f32, c.y as f32, c.z as f32]
            })
            .collect();
        PoseOutput {
            quaternion: tensor(
                matrix_to_quat_wxyz(r).map(|v| v as f32).to_vec(),
                [1, 4],
                device,
            ),
            translation: tensor(TRANSLATION.to_vec(), [1, 3], device),
            size: tensor(SIZE.to_vec(), [1, 3], device),
            canonical: Some(tensor(canonical, [1, 8, 3], device)),
            feature: tensor(vec![0.0], [1, 1], device),
        }
    }

    fn targets_for(r: &Matrix3<f64>, device: &Device) -> PoseTargets {
        let out = output_for(r, device);
        PoseTargets {
            quaternion: out.quaternion,
            translation: out.translation,
            size: out.size,
        }
    }

    fn points(device: &Device) -> Tensor<3> {
        let values = POINTS.iter().flatten().map(|&v| v as f32).collect();
        tensor(values, [1, 8, 3], device)
    }

    /// The symmetry targets of the one instance of `targets` under `symmetry`, with at least
    /// `groups` candidates.
    fn symmetry_of(
        targets: &PoseTargets,
        symmetry: &Symmetry,
        groups: usize,
        device: &Device,
    ) -> SymmetryTargets {
        let q: Vec<f32> = targets
            .quaternion
            .clone()
            .into_data()
            .try_to_vec()
            .expect("f32");
        SymmetryTargets::new(&[[q[0], q[1], q[2], q[3]]], &[symmetry], groups, device)
    }

    /// The invariant loss's total for a prediction of `predicted` against the truth `truth`.
    fn loss_of(predicted: &Matrix3<f64>, truth: &Matrix3<f64>, symmetry: &Symmetry) -> [f64; 2] {
        let device = Device::flex();
        let targets = targets_for(truth, &device);
        let symmetry = symmetry_of(&targets, symmetry, 1, &device);
        [Loss::l2(), Loss::OFFICIAL].map(|loss| {
            let terms = invariant_training_loss(
                &output_for(predicted, &device),
                &targets,
                &symmetry,
                points(&device),
                loss,
                10.0,
            );
            f64::from(terms.total.into_scalar::<f32>())
        })
    }

    /// The truth: an arbitrary camera-to-object rotation.
    fn truth() -> Matrix3<f64> {
        rot_x(0.4) * rot_y(-1.1) * rot_z(0.3)
    }

    #[test]
    fn a_continuous_symmetry_costs_nothing_for_any_twist_of_the_truth() {
        let about_y = Symmetry::ABOUT_Y;
        for k in 0..12 {
            let twist = rot_y(k as f64 * std::f64::consts::TAU / 12.0);
            let [l2, huber] = loss_of(&(twist * truth()), &truth(), &about_y);
            // L2 keeps the 1e-6 of its square roots per term.
            assert!(l2 < 2e-5 && huber < 1e-9, "twist {k}: {l2} {huber}");
        }
        // Tilting the axis does cost.
        let [l2, huber] = loss_of(&(rot_x(0.3) * truth()), &truth(), &about_y);
        assert!(l2 > 0.1 && huber > 1e-3, "{l2} {huber}");
        // Without the symmetry, the twist costs too.
        let [l2, _] = loss_of(&(rot_y(1.0) * truth()), &truth(), &Symmetry::None);
        assert!(l2 > 0.1, "{l2}");
    }

    #[test]
    fn a_finite_group_costs_its_minimum_over_its_rotations() {
        // The half turns about the model's axes, with the identity.
        let group = Symmetry::Discrete {
            rotations: [
                Matrix3::identity(),
                rot_x(std::f64::consts::PI),
                rot_y(std::f64::consts::PI),
                rot_z(std::f64::consts::PI),
            ]
            .iter()
            .map(|m| {
                let mut row = [0.0; 9];
                row.copy_from_slice(m.transpose().as_slice());
                row
            })
            .collect(),
        };
        for s in group.rotations() {
            let [l2, huber] = loss_of(&(s * truth()), &truth(), &group);
            assert!(l2 < 2e-5 && huber < 1e-9, "{s}: {l2} {huber}");
        }
        // A quarter turn is not in the group; the minimum is the nearest element's loss.
        let quarter = rot_y(std::f64::consts::FRAC_PI_2) * truth();
        let [l2, _] = loss_of(&quarter, &truth(), &group);
        assert!(l2 > 0.1, "{l2}");
    }

    #[test]
    fn instances_without_symmetry_have_the_usual_loss() {
        let device = Device::flex();
        let predicted = rot_z(0.2) * truth();
        let targets = targets_for(&truth(), &device);
        let symmetry = symmetry_of(&targets, &Symmetry::None, 3, &device);
        assert_eq!(symmetry.candidates.dims(), [1, 3, 4]);
        for loss in [Loss::l2(), Loss::OFFICIAL] {
            let output = output_for(&predicted, &device);
            let usual = training_loss(&output, &targets, points(&device), loss, 10.0);
            let invariant =
                invariant_training_loss(&output, &targets, &symmetry, points(&device), loss, 10.0);
            let [a, b] = [usual.total, invariant.total].map(|t| t.into_scalar::<f32>());
            assert!(
                (a - b).abs() <= 1e-6 * a.abs().max(1.0),
                "{loss}: {a} vs {b}"
            );
            assert!(a > 1e-3);
        }
    }
}
