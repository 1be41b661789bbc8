//! VI-Net's training batches, made from cache records on the loader's thread: each instance's
//! points turned (the official random rotation), centred by its noisy translation and divided
//! by its noisy diagonal, binned into the two maps with its (augmented) colours; the rotation
//! target in the network's axis order, its bins, and the jittered bins the I-branch trains in.

use burn::tensor::{Device, Tensor, TensorData};
use dualpose_data::DataError;
use dualpose_data::cache::Record;
use dualpose_data::instance::unit_colour;
use dualpose_data::loader::BatchRng;
use dualpose_geometry::datasets::Dataset;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_geometry::rotation::{quat_wxyz_to_matrix, rot_x, rot_y, rot_z};
use dualpose_model::vinet::loss::VINetTargets;
use dualpose_model::vinet::target::{RotationTarget, input_maps, jitter_bins, rotation_target};
use dualpose_model::vinet::{VINetInput, ViewpointBins};
use rand::Rng;

use super::colour::synthetic_noise;
use dualpose_data::colour::ColourJitter;
use std::ops::Range;
use std::sync::Arc;

use dualpose_data::nocs::Style;

use crate::config::{Config, SourceSection, VINetSection};
use crate::stage::{StageBatch, share_size};

/// A batch on the device.
#[derive(Debug, Clone)]
pub struct VINetBatch {
    /// The maps.
    pub input: VINetInput,
    /// The rotation targets.
    pub targets: VINetTargets,
    /// The (jittered) bins the I-branch trains in.
    pub bins: Vec<ViewpointBins>,
    /// Record indices over the concatenated caches.
    pub indices: Vec<usize>,
}

/// One instance's maps and targets, on the host.
struct Instance {
    dis: Vec<f32>,
    rgb: Vec<f32>,
    target: RotationTarget,
    bins: ViewpointBins,
}

/// The records (indices over the concatenated training caches) of CAMERA-style sources: the
/// synthetic images, whose colours get `rgb_add_noise`'s per-pixel parts as the official code
/// gives only them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SyntheticRecords(pub Arc<Vec<Range<usize>>>);

impl SyntheticRecords {
    /// The ranges of `config`'s CAMERA-style training sources among `ranges` (each source's
    /// records, in `[[data.train]]` order).
    pub fn of(config: &Config, ranges: &[Range<usize>]) -> Self {
        let synthetic = config
            .data
            .train
            .iter()
            .zip(ranges)
            .filter(
                |(source, _)| matches!(source, SourceSection::Nocs(n) if n.style == Style::Camera),
            )
            .map(|(_, range)| range.clone())
            .collect();
        Self(Arc::new(synthetic))
    }

    /// Whether record `index` is synthetic.
    pub fn contains(&self, index: usize) -> bool {
        self.0.iter().any(|r| r.contains(&index))
    }
}

/// What the batches are made with.
#[derive(Debug, Clone)]
pub struct VINetBatcher {
    /// The maps' grid.
    pub grid: usize,
    /// The settings of `[vinet]`.
    pub settings: VINetSection,
    /// Which records are synthetic.
    pub synthetic: SyntheticRecords,
}

impl VINetBatcher {
    /// The batch of `records` (record indices `indices`) on `device`, its random draws from
    /// `rng`. A record without targets, or a symmetric one whose canonical rotation is
    /// undefined, is an error naming its index.
    pub fn batch(
        &self,
        records: &[Record],
        indices: Vec<usize>,
        rng: &mut BatchRng,
        device: &Device,
    ) -> Result<VINetBatch, DataError> {
        let n = self.grid;
        let m = n / 2;
        let mut instances = Vec::with_capacity(records.len());
        for (record, &index) in records.iter().zip(&indices) {
            let instance = self.instance(record, index, rng).ok_or_else(|| {
                DataError::format(
                    std::path::Path::new("."),
                    format!(
                        "cache record {index} (image {} instance {}): no rotation target for VI-Net (no targets, or a symmetric instance whose canonical rotation is undefined)",
                        record.image, record.instance_id
                    ),
                )
            })?;
            instances.push(instance);
        }
        let b = instances.len();
        let mut dis = Vec::with_capacity(b * n * n);
        let mut rgb = Vec::with_capacity(3 * b * n * n);
        let mut targets = Vec::with_capacity(b);
        let mut bins = Vec::with_capacity(b);
        for instance in instances {
            dis.extend(instance.dis);
            rgb.extend(instance.rgb);
            targets.push(instance.target);
            bins.push(instance.bins);
        }
        Ok(VINetBatch {
            input: VINetInput {
                dis: Tensor::from_data(TensorData::new(dis, [b, 1, n, n]), device),
                rgb: Tensor::from_data(TensorData::new(rgb, [b, 3, n, n]), device),
            },
            targets: VINetTargets::new(&targets, m, device),
            bins,
            indices,
        })
    }

    /// One record's maps and targets (the official `TrainingDataset._read_data` in its rotation
    /// mode, on the record's points).
    fn instance(&self, record: &Record, index: usize, rng: &mut BatchRng) -> Option<Instance> {
        let s = &self.settings;
        let pose = RecordPose::of(record)?;
        let turn = random_turn(s.rotation_degrees, rng);
        let turned = pose.rotation * turn;
        // Points about the object's centre, turned in its own frame, then moved by the noisy
        // translation and scaled by the noisy diagonal.
        let carry = turned * pose.rotation.transpose();
        let noise_t =
            Vector3::from_fn(|_, _| rng.random_range(-s.translation_noise..=s.translation_noise));
        let [low, high] = s.scale_noise;
        let noise_s = rng.random_range(low..=high);
        let scale = noise_s / pose.size.norm().max(1e-12);
        let points: Vec<[f32; 3]> = record
            .observed
            .points
            .iter()
            .map(|p| {
                let p = Vector3::from(p.map(f64::from));
                let q = (carry * (p - pose.translation) - noise_t) * scale;
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        let synthetic = self.synthetic.contains(index);
        let colours = record_colours(record, s.colour_augment, synthetic, rng);
        let (dis, rgb) = input_maps(&points, &colours, self.grid);
        let symmetric = Dataset::Nocs.is_symmetric(u32::from(record.class_id));
        let m = self.grid / 2;
        let target = rotation_target(&to_rows(&turned), symmetric, m)?;
        let bins = jitter_bins(target.bins, m, rng);
        Some(Instance {
            dis,
            rgb,
            target,
            bins,
        })
    }
}

/// A record's ground truth in the flipped frame, as the official augmentation uses it.
pub(crate) struct RecordPose {
    /// Object to camera.
    pub rotation: Matrix3<f64>,
    /// The object's centre relative to the record's centroid, metres.
    pub translation: Vector3<f64>,
    /// The box's extents, metres.
    pub size: Vector3<f64>,
}

impl RecordPose {
    /// The pose of `record`; `None` without targets.
    pub fn of(record: &Record) -> Option<Self> {
        let t = record.targets?;
        // The cache holds the camera-to-object rotation's quaternion; the object-to-camera one
        // is its transpose.
        Some(Self {
            rotation: quat_wxyz_to_matrix(t.quaternion.map(f64::from)).transpose(),
            translation: Vector3::from(t.translation.map(f64::from)),
            size: Vector3::from(t.size.map(f64::from)),
        })
    }
}

/// The official random rotation (`random_rotate`): about x, y and z by angles uniform in
/// `[-degrees, degrees]`, drawn in that order; the identity, drawing nothing, for 0.
pub(crate) fn random_turn(degrees: f64, rng: &mut BatchRng) -> Matrix3<f64> {
    if degrees > 0.0 {
        let d = degrees.to_radians();
        let mut angle = || rng.random_range(-d..=d);
        rot_x(angle()) * rot_y(angle()) * rot_z(angle())
    } else {
        Matrix3::identity()
    }
}

/// The record's point colours in [0, 1], with the official colour handling when `augment`
/// (the jitter, and on a `synthetic` record the per-pixel noise).
pub(crate) fn record_colours(
    record: &Record,
    augment: bool,
    synthetic: bool,
    rng: &mut BatchRng,
) -> Vec<[f32; 3]> {
    let mut colours: Vec<[f32; 3]> = record
        .observed
        .colours
        .iter()
        .map(|c| unit_colour(c))
        .collect();
    if augment {
        ColourJitter::OFFICIAL.apply(&mut colours, rng);
        if synthetic {
            synthetic_noise(&mut colours, rng);
        }
    }
    colours
}

fn to_rows(r: &Matrix3<f64>) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]))
}

impl StageBatch for VINetBatch {
    fn len(&self) -> usize {
        self.indices.len()
    }

    fn indices(&self) -> &[usize] {
        &self.indices
    }

    fn split(&self, parts: usize) -> Result<Vec<Self>, String> {
        let size = share_size(self.len(), parts)?;
        Ok((0..parts)
            .map(|r| {
                let (at, t) = (r * size, &self.targets);
                VINetBatch {
                    input: VINetInput {
                        dis: self.input.dis.clone().narrow(0, at, size),
                        rgb: self.input.rgb.clone().narrow(0, at, size),
                    },
                    targets: VINetTargets {
                        rotation: t.rotation.clone().narrow(0, at, size),
                        azimuth: t.azimuth.clone().narrow(0, at, size),
                        colatitude: t.colatitude.clone().narrow(0, at, size),
                    },
                    bins: self.bins[at..at + size].to_vec(),
                    indices: self.indices[at..at + size].to_vec(),
                }
            })
            .collect())
    }

    fn moved_to(self, device: &Device) -> Self {
        let t = self.targets;
        VINetBatch {
            input: VINetInput {
                dis: self.input.dis.to_device(device),
                rgb: self.input.rgb.to_device(device),
            },
            targets: VINetTargets {
                rotation: t.rotation.to_device(device),
                azimuth: t.azimuth.to_device(device),
                colatitude: t.colatitude.to_device(device),
            },
            bins: self.bins,
            indices: self.indices,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_camera_style_sources_are_synthetic() {
        let text = "[data]\nroot = \"data\"\n\n[[data.train]]\nstyle = \"camera\"\nlist = \"a.txt\"\n\n[[data.train]]\nstyle = \"real\"\nlist = \"b.txt\"\n";
        let config = Config::parse(text, &[]).expect("two sources");
        let synthetic = SyntheticRecords::of(&config, &[0..10, 10..15]);
        assert!(synthetic.contains(0) && synthetic.contains(9));
        assert!(!synthetic.contains(10) && !synthetic.contains(14) && !synthetic.contains(15));
        assert!(!SyntheticRecords::default().contains(0));
    }
}
