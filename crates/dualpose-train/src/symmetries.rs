//! The symmetry of each training class, which the invariant loss reads (`optim.symmetry =
//! "invariant"`): NOCS's rule for its categories (any turn about y for bottle, bowl and can),
//! and for instance-level data the symmetry found in each object's model (`models.json` of the
//! caches).

use std::collections::BTreeMap;
use std::sync::Arc;

use burn::tensor::Device;
use dualpose_data::cache::Record;
use dualpose_geometry::datasets::Level;
use dualpose_geometry::symmetry::Symmetry;
use dualpose_model::symmetric_loss::{SymmetryLoss, SymmetryTargets, candidates_of};

use crate::config::Config;
use crate::error::{Result, fail};

/// The symmetry of each class of a run's training data.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SymmetryTable {
    by_class: BTreeMap<u8, Symmetry>,
    /// Candidate targets per instance (the largest group's, both signs).
    candidates: usize,
}

impl SymmetryTable {
    /// The table of `config`'s training data when it trains with the invariant loss, else
    /// `None`. Instance-level caches without models are an error naming `optim.symmetry`.
    pub(crate) fn of_config(config: &Config) -> Result<Option<Arc<Self>>> {
        if config.optim.symmetry != SymmetryLoss::Invariant {
            return Ok(None);
        }
        let dataset = config.training_dataset()?;
        let by_class: BTreeMap<u8, Symmetry> = match dataset.level() {
            Level::Category => dataset
                .labels()
                .into_iter()
                .map(|(label, _)| {
                    (
                        label,
                        Symmetry::nocs(dataset.is_symmetric(u32::from(label))),
                    )
                })
                .collect(),
            Level::Instance => {
                let found: BTreeMap<u8, Symmetry> = crate::prepare::cache_models(config)?
                    .models
                    .into_iter()
                    .map(|(class, model)| (class, model.symmetry))
                    .collect();
                if found.is_empty() {
                    fail!(Config["optim.symmetry"];
                        "optim.symmetry = \"invariant\" reads each object's symmetry from the caches' models.json, and the caches of data.train hold none"
                    );
                }
                found
            }
        };
        Ok(Some(Arc::new(Self::new(by_class))))
    }

    /// The table of `by_class`.
    pub(crate) fn new(by_class: BTreeMap<u8, Symmetry>) -> Self {
        let candidates = by_class.values().map(candidates_of).max().unwrap_or(1);
        Self {
            by_class,
            candidates,
        }
    }

    /// The symmetry targets of `records` (a class not in the table has no symmetry; a record
    /// without targets gets the identity, which its stacking refuses anyway).
    pub(crate) fn targets(&self, records: &[Record], device: &Device) -> SymmetryTargets {
        const NONE: Symmetry = Symmetry::None;
        let quaternions: Vec<[f32; 4]> = records
            .iter()
            .map(|r| r.targets.map_or([1.0, 0.0, 0.0, 0.0], |t| t.quaternion))
            .collect();
        let symmetries: Vec<&Symmetry> = records
            .iter()
            .map(|r| self.by_class.get(&r.class_id).unwrap_or(&NONE))
            .collect();
        SymmetryTargets::new(&quaternions, &symmetries, self.candidates, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualpose_data::instance::{Observed, Targets};

    fn record(class_id: u8, quaternion: [f32; 4]) -> Record {
        Record {
            class_id,
            instance_id: 1,
            image: 0,
            observed: Observed {
                dis: Vec::new(),
                rgb: Vec::new(),
                points: Vec::new(),
                colours: Vec::new(),
                centroid: Default::default(),
                pixel_count: 0,
            },
            targets: Some(Targets {
                translation: [0.0; 3],
                size: [0.1; 3],
                quaternion,
            }),
        }
    }

    #[test]
    fn the_targets_carry_each_class_symmetry() {
        // Class 1 none, 2 any turn about z, 3 the half turn about x (with the identity).
        let half_x = [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0];
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let table = SymmetryTable::new(BTreeMap::from([
            (1, Symmetry::None),
            (2, Symmetry::Axis { axis: 2 }),
            (
                3,
                Symmetry::Discrete {
                    rotations: vec![identity, half_x],
                },
            ),
        ]));
        let q = [1.0, 0.0, 0.0, 0.0];
        let records = [record(1, q), record(2, q), record(3, q), record(9, q)];
        let targets = table.targets(&records, &burn::tensor::Device::flex());
        // Four candidates: both signs of the group's two rotations.
        assert_eq!(targets.candidates.dims(), [4, 4, 4]);
        let axis: Vec<f32> = targets.axis.into_data().try_to_vec().unwrap();
        assert_eq!(axis, [0., 0., 0., 0., 0., 1., 0., 0., 0., 0., 0., 0.]);
        let candidates: Vec<f32> = targets.candidates.into_data().try_to_vec().unwrap();
        // The group's instance: q, -q, the half turn about x (0, 1, 0, 0 up to sign), its negation.
        let third = &candidates[32..48];
        assert_eq!(&third[..8], &[1., 0., 0., 0., -1., 0., 0., 0.]);
        assert!((third[9].abs() - 1.0).abs() < 1e-6 && (third[9] + third[13]).abs() < 1e-6);
        // The others repeat their own target.
        for i in [0, 1, 3] {
            let rows = &candidates[16 * i..16 * (i + 1)];
            assert!(rows.chunks(4).all(|r| r == q), "{i}: {rows:?}");
        }
    }
}
