//! VI-Net's poses at test time, as the official `test_func`: each object's points centred by
//! their mean and sampled, the translation-and-size network on them, then the rotation network
//! on the same points centred by the estimated translation and divided by the estimated
//! diagonal; one batched forward of each network in evaluation mode.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use dualpose_data::instance::{InstancePixels, sample_indices};
use dualpose_geometry::camera::flip;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_geometry::similarity::Similarity;
use dualpose_model::vinet::pointnet::{TsInput, TsNet, TsNetConfig};
use dualpose_model::vinet::target::{from_network_axes, input_maps};
use dualpose_model::vinet::{VINet, VINetInput};
use rand::Rng;

use super::predict::trained_points;
use super::ts::{FOLDER, load_ts};
use super::{VINetState, load_vinet};
use crate::checkpoint;
use crate::error::{Context, Result, TrainError, fail};
use crate::pose::PoseEstimate;

/// One vector per object.
type Vectors = Vec<Vector3<f64>>;

/// One object's sampled points in the network's (flipped) frame, centred by the mean of all its
/// points, with their colours in [0, 1].
struct Sampled {
    centre: Vector3<f64>,
    points: Vec<[f32; 3]>,
    colours: Vec<[f32; 3]>,
    class: usize,
}

/// A trained VI-Net, both networks, ready to estimate poses.
pub struct VINetEstimator {
    rotation: VINet,
    grid: usize,
    ts: TsNet,
    ts_config: TsNetConfig,
    points: usize,
    device: Device,
    /// The rotation checkpoint's state.
    pub state: VINetState,
}

impl VINetEstimator {
    /// Loads the VI-Net rotation checkpoint `dir` and the newest checkpoint of its run folder's
    /// translation-and-size stage (`ts/`) onto `device`.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let (rotation, state) = load_vinet(dir, device)?;
        let run = checkpoint::run_folder(dir);
        let ts_run = run.join(FOLDER);
        let ts_dir = checkpoint::resolve(&ts_run).with_context(|| {
            format!(
                "VI-Net's translation and size: {} has no trained translation-and-size stage (train it with [vinet.ts] enabled = true, or evaluate the rotation on another model's with `dualpose eval --vinet`)",
                run.display()
            )
        })?;
        let (ts, ts_state) = load_ts(&ts_dir, device)?;
        Ok(Self {
            rotation,
            grid: state.model.grid,
            ts,
            ts_config: ts_state.model,
            points: trained_points(dir)?,
            device: device.clone(),
            state,
        })
    }

    /// The pose of each object from its pixels (OpenCV camera frame) and its NOCS class id
    /// (1-based); object `i` samples its points with `rngs[i]`. An object without more than
    /// `min_points` pixels gets `None`; one without a class is an error (the size
    /// head is per class).
    pub fn estimate<R: Rng>(
        &self,
        pixels: &[InstancePixels],
        classes: &[Option<u8>],
        rngs: &mut [R],
        min_points: usize,
    ) -> Result<Vec<Option<PoseEstimate>>> {
        if pixels.len() != rngs.len() || pixels.len() != classes.len() {
            return Err(TrainError::invalid(format!(
                "{} objects, {} classes and {} random generators",
                pixels.len(),
                classes.len(),
                rngs.len()
            )));
        }
        let mut sampled = Vec::new();
        let mut kept = Vec::new();
        for (i, ((p, class), rng)) in pixels.iter().zip(classes).zip(rngs).enumerate() {
            if p.points.is_empty() || p.points.len() <= min_points {
                continue;
            }
            let class = self.class_index(*class, i)?;
            sampled.push(self.sample(p, class, rng));
            kept.push(i);
        }
        let mut out = vec![None; pixels.len()];
        if kept.is_empty() {
            return Ok(out);
        }
        let (translations, sizes) = self.translation_and_size(&sampled)?;
        let rotations = self.rotations(&sampled, &translations, &sizes)?;
        for (k, &i) in kept.iter().enumerate() {
            let size = sizes[k];
            let scale = size.norm();
            out[i] = Some(PoseEstimate {
                pose: Similarity {
                    rotation: rotations[k],
                    translation: flip(&(sampled[k].centre + translations[k])),
                    scale,
                },
                scales: (size / scale.max(1e-12)).into(),
            });
        }
        Ok(out)
    }

    fn class_index(&self, class: Option<u8>, object: usize) -> Result<usize> {
        let Some(class) = class else {
            fail!(
                "object {object} has no class: VI-Net's size head is per class (give the objects' classes, e.g. a *_meta.txt)"
            );
        };
        match usize::from(class).checked_sub(1) {
            Some(c) if c < self.ts_config.classes => Ok(c),
            _ => fail!(
                "object {object}: class id {class} is outside the network's {} classes (1-based)",
                self.ts_config.classes
            ),
        }
    }

    /// The official test sample: the mean of every point, then `points` of them drawn.
    fn sample<R: Rng>(&self, pixels: &InstancePixels, class: usize, rng: &mut R) -> Sampled {
        let n = pixels.points.len();
        let centre = pixels.points.iter().map(flip).sum::<Vector3<f64>>() / n as f64;
        let chosen = sample_indices(n, self.points, rng);
        Sampled {
            centre,
            points: chosen
                .iter()
                .map(|&k| {
                    let q = flip(&pixels.points[k]) - centre;
                    [q.x as f32, q.y as f32, q.z as f32]
                })
                .collect(),
            colours: chosen
                .iter()
                .map(|&k| pixels.colours[k].map(|v| f32::from(v) / 255.0))
                .collect(),
            class,
        }
    }

    /// The translations (relative to each object's centre, flipped frame) and sizes.
    fn translation_and_size(&self, sampled: &[Sampled]) -> Result<(Vectors, Vectors)> {
        let points: Vec<_> = sampled.iter().map(|s| s.points.clone()).collect();
        let colours: Vec<_> = sampled.iter().map(|s| s.colours.clone()).collect();
        let classes: Vec<_> = sampled.iter().map(|s| s.class).collect();
        let input = TsInput::new(&self.ts_config, &points, &colours, &classes, &self.device)
            .context("VI-Net's translation-and-size input")?;
        let out = self.ts.forward(&input);
        let rows = |t: Tensor<2>| -> Result<Vec<Vector3<f64>>> {
            let v = t
                .into_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .map_err(|e| TrainError::invalid(format!("reading VI-Net's output: {e:?}")))?;
            Ok(v.chunks_exact(3)
                .map(|c| Vector3::new(c[0].into(), c[1].into(), c[2].into()))
                .collect())
        };
        Ok((rows(out.translation)?, rows(out.size)?))
    }

    /// The object-to-camera rotations (OpenCV frame): the rotation network on the same points
    /// centred by the translation and divided by the diagonal (`+ 1e-8`, as official).
    fn rotations(
        &self,
        sampled: &[Sampled],
        translations: &[Vector3<f64>],
        sizes: &[Vector3<f64>],
    ) -> Result<Vec<Matrix3<f64>>> {
        let n = self.grid;
        let (mut dis, mut rgb) = (Vec::new(), Vec::new());
        for ((s, t), size) in sampled.iter().zip(translations).zip(sizes) {
            let scale = size.norm() + 1e-8;
            let points: Vec<[f32; 3]> = s
                .points
                .iter()
                .map(|p| std::array::from_fn(|a| ((f64::from(p[a]) - t[a]) / scale) as f32))
                .collect();
            let (d, c) = input_maps(&points, &s.colours, n);
            dis.extend(d);
            rgb.extend(c);
        }
        camera_rotations(&self.rotation, n, dis, rgb, &self.device)
    }
}

/// The object-to-camera rotations (OpenCV frame) VI-Net's rotation network gives for the
/// channel-first maps `dis` and `rgb` of `n x n` cells, one forward in evaluation mode (the bins
/// of the largest logits).
pub(crate) fn camera_rotations(
    model: &VINet,
    n: usize,
    dis: Vec<f32>,
    rgb: Vec<f32>,
    device: &Device,
) -> Result<Vec<Matrix3<f64>>> {
    let b = dis.len() / (n * n);
    let input = VINetInput {
        dis: Tensor::from_data(TensorData::new(dis, [b, 1, n, n]), device),
        rgb: Tensor::from_data(TensorData::new(rgb, [b, 3, n, n]), device),
    };
    let values = model
        .forward(input, None)
        .rotation
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .map_err(|e| TrainError::invalid(format!("reading VI-Net's rotations: {e:?}")))?;
    Ok(values
        .chunks_exact(9)
        .map(network_rotation_to_camera)
        .collect())
}

/// A rotation of the network (row-major, its axis order, flipped frame) as the object-to-camera
/// rotation in the OpenCV frame.
fn network_rotation_to_camera(v: &[f32]) -> Matrix3<f64> {
    let r: [[f64; 3]; 3] =
        std::array::from_fn(|a| std::array::from_fn(|c| f64::from(v[3 * a + c])));
    let r = from_network_axes(&r);
    dualpose_geometry::similarity::z180() * Matrix3::from_fn(|a, c| r[a][c])
}
