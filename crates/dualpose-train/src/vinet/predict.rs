//! VI-Net's rotation at test time on objects whose translation and size another model
//! estimated (DualPoseNet's explicit decoder; the measured alternative to VI-Net's own
//! translation-and-size network, [`super::estimate`]): each object's points centred by that translation and divided by that diagonal,
//! sampled and binned into the maps, one batched forward in evaluation mode (running
//! statistics, the bins of the largest logits).

use std::path::Path;

use burn::tensor::Device;
use dualpose_data::instance::{InstancePixels, sample_indices};
use dualpose_geometry::camera::flip;
use dualpose_geometry::nalgebra::Matrix3;
use dualpose_geometry::similarity::Similarity;
use dualpose_model::vinet::VINet;
use dualpose_model::vinet::target::input_maps;
use rand::Rng;

use super::estimate::camera_rotations;
use super::load_vinet;
use crate::checkpoint;
use crate::config::VINetSection;
use crate::error::{Result, TrainError};

/// A trained VI-Net ready to give rotations.
pub struct VINetRotation {
    model: VINet,
    grid: usize,
    points: usize,
    device: Device,
}

impl VINetRotation {
    /// Loads the VI-Net checkpoint `path` (a checkpoint folder, its `model.bpk`, or a run
    /// folder) onto `device`; it samples as many points per object as it trained on (its run
    /// folder's `vinet.points`).
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let dir = checkpoint::resolve(path)?;
        let (model, state) = load_vinet(&dir, device)?;
        Ok(Self {
            model,
            grid: state.model.grid,
            points: trained_points(&dir)?,
            device: device.clone(),
        })
    }

    /// The object-to-camera rotation (OpenCV camera frame) of each object, given its pixels
    /// and an estimate whose translation and scale (the box diagonal) centre and scale its
    /// points; object `i` samples its points with `rngs[i]`. An object without pixels gets
    /// `None`.
    pub fn rotations<R: Rng>(
        &self,
        objects: &[(&InstancePixels, Similarity)],
        rngs: &mut [&mut R],
    ) -> Result<Vec<Option<Matrix3<f64>>>> {
        if objects.len() != rngs.len() {
            return Err(TrainError::invalid(format!(
                "{} objects but {} random generators",
                objects.len(),
                rngs.len()
            )));
        }
        let n = self.grid;
        let (mut dis, mut rgb, mut kept) = (Vec::new(), Vec::new(), Vec::new());
        for (i, ((pixels, pose), rng)) in objects.iter().zip(rngs.iter_mut()).enumerate() {
            if pixels.points.is_empty() || pose.scale <= 0.0 {
                continue;
            }
            let (d, c) = self.maps(pixels, pose, rng);
            dis.extend(d);
            rgb.extend(c);
            kept.push(i);
        }
        let mut rotations = vec![None; objects.len()];
        if kept.is_empty() {
            return Ok(rotations);
        }
        let computed = camera_rotations(&self.model, n, dis, rgb, &self.device)?;
        for (&i, rotation) in kept.iter().zip(computed) {
            rotations[i] = Some(rotation);
        }
        Ok(rotations)
    }

    /// One object's maps, channel-first: its points in the network's (flipped) frame, centred
    /// by the estimate's translation and divided by its diagonal, `points` of them sampled.
    fn maps<R: Rng>(
        &self,
        pixels: &InstancePixels,
        pose: &Similarity,
        rng: &mut R,
    ) -> (Vec<f32>, Vec<f32>) {
        let centre = flip(&pose.translation);
        let chosen = sample_indices(pixels.points.len(), self.points, rng);
        let points: Vec<[f32; 3]> = chosen
            .iter()
            .map(|&k| {
                let q = (flip(&pixels.points[k]) - centre) / pose.scale;
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        let colours: Vec<[f32; 3]> = chosen
            .iter()
            .map(|&k| pixels.colours[k].map(|v| f32::from(v) / 255.0))
            .collect();
        input_maps(&points, &colours, self.grid)
    }
}

/// The points per object a VI-Net checkpoint trained on: `vinet.points` of its run folder's
/// `config.toml` (the default without one).
pub(crate) fn trained_points(dir: &Path) -> Result<usize> {
    let Some((path, table)) = checkpoint::run_config(dir)? else {
        return Ok(VINetSection::default().points);
    };
    match table.get("vinet").and_then(|v| v.get("points")) {
        None => Ok(VINetSection::default().points),
        Some(value) => value
            .as_integer()
            .and_then(|p| usize::try_from(p).ok())
            .filter(|&p| p > 0)
            .ok_or_else(|| {
                TrainError::config(
                    "vinet.points",
                    format!(
                        "{}: vinet.points = {value} must be a positive integer",
                        path.display()
                    ),
                )
            }),
    }
}
