//! Inference on one RGB-D frame: poses, sizes and 3D boxes of its masked objects, and an
//! overlay of the projected boxes and axes on the colour image.

use std::path::{Path, PathBuf};

use dualpose_data::instance::{InstancePixels, masked_pixels};
use dualpose_data::nocs::{DepthMap, InstanceMask, RgbImage, read_meta};
use dualpose_geometry::camera::Intrinsics;
use dualpose_geometry::iou::transformed_corners;
use dualpose_geometry::nalgebra::Vector3;
use dualpose_plot::Image;
use serde::Serialize;

use dualpose_model::infer::InferConfig;
use dualpose_model::refine::RefineConfig;

use crate::checkpoint;
use crate::config::Config;
use crate::error::{Result, TrainError, fail};
use crate::predict::{PoseEstimate, PoseEstimator, object_rng};
use crate::progress::Progress;

/// One frame to run on, already read.
pub struct FrameInput<'a> {
    /// Colour image.
    pub color: &'a RgbImage,
    /// Depth image (same size).
    pub depth: &'a DepthMap,
    /// Instance ids per pixel (0 and 255 background), or a binary 0 / 255 mask of one object.
    pub mask: &'a InstanceMask,
    /// The depth image's file, for messages.
    pub depth_path: &'a Path,
    /// The mask's file, for messages.
    pub mask_path: &'a Path,
    /// `(instance id, class id)` pairs naming the class of instances (from a NOCS
    /// `*_meta.txt`, [`classes_of_meta`], or given directly); instances not listed have none.
    pub classes: Vec<(u8, u8)>,
    /// The run's `(class id, name)` pairs ([`checkpoint::run_classes`]), which name the output's
    /// classes.
    pub class_names: &'a [(u8, String)],
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
}

/// One object of the output.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectPose {
    /// The id in the mask.
    pub instance_id: u8,
    /// The class id from the meta file.
    pub class_id: Option<u8>,
    /// The class name.
    pub class: Option<String>,
    /// Pixels with depth.
    pub points: usize,
    /// Passes of the outlier-filtered inference.
    pub passes: usize,
    /// `[[s R, t], [0, 0, 0, 1]]`, row-major, OpenCV camera frame, metres.
    pub pose: [[f64; 4]; 4],
    /// Rotation, object to camera.
    pub rotation: [[f64; 3]; 3],
    /// Translation (the box centre), metres.
    pub translation: [f64; 3],
    /// The metric box diagonal.
    pub scale: f64,
    /// Metric box extents (metres).
    pub size: [f64; 3],
    /// The 8 box corners in the camera frame (NOCS order).
    pub box_corners: [[f64; 3]; 8],
    /// The consistency loss before and after refinement and the steps, when refined.
    pub refinement: Option<(f32, f32, usize)>,
    /// Which estimate the pose is: `explicit`, `refined`, `iterative` (after the second stage)
    /// or `refined+iterative`.
    pub estimate: &'static str,
}

/// The objects of a frame and the overlay.
pub struct FrameInference {
    /// One entry per object with enough points.
    pub objects: Vec<ObjectPose>,
    /// The colour image with the boxes, axes and labels drawn.
    pub overlay: Image,
}

const EDGES: [(usize, usize); 12] = [
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

fn palette(k: usize) -> [u8; 3] {
    const P: [[u8; 3]; 6] = [
        [255, 200, 0],
        [0, 220, 255],
        [255, 80, 200],
        [120, 255, 60],
        [255, 140, 40],
        [180, 120, 255],
    ];
    P[k % P.len()]
}

/// The instance ids of a mask: its ids other than 0 and 255, or 255 for a binary mask.
fn instance_ids(mask: &InstanceMask, path: &Path) -> Result<Vec<u8>> {
    let mut ids: Vec<u8> = mask
        .ids
        .iter()
        .copied()
        .filter(|&v| v != 0 && v != 255)
        .collect();
    ids.sort_unstable();
    ids.dedup();
    if ids.is_empty() && mask.ids.contains(&255) && mask.ids.contains(&0) {
        ids.push(255);
    }
    if ids.is_empty() {
        fail!(
            "{}: no instance in the mask (every pixel is background)",
            path.display()
        );
    }
    Ok(ids)
}

/// Runs `predictor` on every instance of the frame (refined when the predictor refines).
pub fn infer_frame(
    frame: &FrameInput,
    predictor: &dyn PoseEstimator,
    progress: &dyn Progress,
) -> Result<FrameInference> {
    let size = check_sizes(frame)?;
    let ids = instance_ids(frame.mask, frame.mask_path)?;
    let mut objects = Vec::new();
    let mut overlay = Image::from_rgb(size.0, size.1, frame.color.data.clone())
        .ok_or_else(|| TrainError::invalid("the colour image has an unexpected size"))?;
    let (kept, pixels_kept) = usable_instances(frame, &ids, predictor.min_points(), progress);
    let class_of = |id: u8| {
        frame
            .classes
            .iter()
            .find(|(instance, _)| *instance == id)
            .map(|&(_, class)| class)
    };
    let classes: Vec<_> = kept.iter().map(|&(_, id)| class_of(id)).collect();
    // Every instance of the frame in one batched forward per pass.
    let mut rngs: Vec<_> = kept.iter().map(|&(k, _)| object_rng(0, 0, k)).collect();
    let predictions = predictor.predict_objects(&pixels_kept, &classes, &mut rngs)?;
    for (((k, id), pixels), prediction) in kept.into_iter().zip(&pixels_kept).zip(predictions) {
        let found = [
            ("refined+iterative", prediction.refined_iterative),
            ("iterative", prediction.iterative),
            ("refined", prediction.refined),
            ("explicit", prediction.explicit),
            ("vinet", prediction.vinet),
        ]
        .into_iter()
        .find_map(|(name, e)| e.map(|e| (name, e)));
        let Some((source, estimate)) = found else {
            continue;
        };
        let class_id = class_of(id);
        let class = class_id.and_then(|c| {
            let named = frame.class_names.iter().find(|(id, _)| *id == c);
            named.map(|(_, name)| name.clone())
        });
        let object = object_pose(id, class_id, class, pixels.len(), &estimate);
        draw(
            &mut overlay,
            &object,
            &estimate,
            &frame.intrinsics,
            palette(k),
        );
        objects.push(ObjectPose {
            passes: prediction.passes,
            refinement: prediction.refinement,
            estimate: source,
            ..object
        });
    }
    Ok(FrameInference { objects, overlay })
}

/// Reads a frame's colour PNG, depth PNG (16-bit in units of `depth_scale` millimetres, or
/// CAMERA's 3-channel encoding, its no-depth value as 0) and instance mask PNG.
pub fn read_frame(
    color: &Path,
    depth: &Path,
    depth_scale: f64,
    mask: &Path,
) -> Result<(RgbImage, DepthMap, InstanceMask)> {
    Ok((
        dualpose_data::nocs::read_color(color)?,
        dualpose_data::nocs::read_depth(depth, true)?.rescaled(depth_scale),
        dualpose_data::nocs::read_mask(mask)?,
    ))
}

/// The `(instance id, class id)` pairs of a NOCS `*_meta.txt`.
pub fn classes_of_meta(path: &Path) -> Result<Vec<(u8, u8)>> {
    Ok(read_meta(path)?
        .iter()
        .map(|e| (e.instance_id, e.class_id))
        .collect())
}

/// The frame's size, after checking that the depth and the mask have the colour image's.
fn check_sizes(frame: &FrameInput) -> Result<(u32, u32)> {
    let size = (frame.color.width, frame.color.height);
    for (path, other) in [
        (frame.depth_path, (frame.depth.width, frame.depth.height)),
        (frame.mask_path, (frame.mask.width, frame.mask.height)),
    ] {
        if other != size {
            fail!(
                "{} is {}x{} but the colour image is {}x{}",
                path.display(),
                other.0,
                other.1,
                size.0,
                size.1
            );
        }
    }
    Ok(size)
}

/// The instances with more than `min_points` pixels with depth (their index among `ids`, id
/// and pixels); the others are skipped with a note.
fn usable_instances(
    frame: &FrameInput,
    ids: &[u8],
    min_points: usize,
    progress: &dyn Progress,
) -> (Vec<(usize, u8)>, Vec<InstancePixels>) {
    let mut kept = Vec::new();
    let mut pixels_kept = Vec::new();
    for (k, &id) in ids.iter().enumerate() {
        let pixels = masked_pixels(
            frame.color,
            frame.depth,
            |i| frame.mask.ids[i] == id,
            None,
            &frame.intrinsics,
        );
        if pixels.len() <= min_points {
            progress.note(&format!(
                "instance {id}: {} pixels with depth, too few for a pose (more than {min_points} needed); skipped",
                pixels.len(),
            ));
            continue;
        }
        kept.push((k, id));
        pixels_kept.push(pixels);
    }
    (kept, pixels_kept)
}

fn object_pose(
    instance_id: u8,
    class_id: Option<u8>,
    class: Option<String>,
    points: usize,
    estimate: &PoseEstimate,
) -> ObjectPose {
    let pose = estimate.pose;
    let m = pose.to_matrix();
    let unit = Vector3::from(estimate.scales);
    let corners = transformed_corners(&m, &unit);
    ObjectPose {
        instance_id,
        class_id,
        class,
        points,
        passes: 0,
        pose: [0, 1, 2, 3].map(|r| [0, 1, 2, 3].map(|c| m[(r, c)])),
        rotation: [0, 1, 2].map(|r| [0, 1, 2].map(|c| pose.rotation[(r, c)])),
        translation: [pose.translation.x, pose.translation.y, pose.translation.z],
        scale: pose.scale,
        size: [0, 1, 2].map(|j| unit[j] * pose.scale),
        box_corners: corners.map(|c| [c.x, c.y, c.z]),
        refinement: None,
        estimate: "explicit",
    }
}

/// Draws an object's box, axes and label.
fn draw(
    overlay: &mut Image,
    object: &ObjectPose,
    estimate: &PoseEstimate,
    intrinsics: &Intrinsics,
    colour: [u8; 3],
) {
    let project = |p: &Vector3<f64>| {
        intrinsics
            .project(p)
            .map(|(u, v)| (u.round() as i64, v.round() as i64))
    };
    let corners: Vec<Vector3<f64>> = object
        .box_corners
        .iter()
        .map(|c| Vector3::from(*c))
        .collect();
    for (a, b) in EDGES {
        if let (Some(pa), Some(pb)) = (project(&corners[a]), project(&corners[b])) {
            overlay.line(pa, pb, colour, 2);
        }
    }
    let pose = estimate.pose;
    let centre = pose.translation;
    let half = Vector3::from(estimate.scales) * pose.scale / 2.0;
    for (axis, rgb) in [(0usize, [255, 0, 0]), (1, [0, 255, 0]), (2, [0, 80, 255])] {
        let tip = centre + pose.rotation.column(axis) * half[axis];
        if let (Some(pa), Some(pb)) = (project(&centre), project(&tip)) {
            overlay.line(pa, pb, rgb, 3);
        }
    }
    if let Some((u, v)) = project(&corners[0]) {
        let label = match &object.class {
            Some(name) => format!("#{} {name}", object.instance_id),
            None => format!("#{}", object.instance_id),
        };
        overlay.text(&label, u, v - 10, colour);
    }
}

/// Where [`frame_settings`] took the settings from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SettingsSource {
    /// The configuration passed in.
    Given,
    /// The resolved `config.toml` that training wrote into the checkpoint's run folder.
    RunFolder(PathBuf),
    /// Neither exists: the defaults (the official values, Huber loss).
    Defaults,
}

/// What inference with a checkpoint applies ([`frame_settings`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameSettings {
    /// The outlier-filtered inference (`[infer]`).
    pub infer: InferConfig,
    /// The refinement of pose consistency (`[refine]`, with the checkpoint's loss).
    pub refine: RefineConfig,
    /// What the second stage applies (`[iterative]`'s test settings).
    pub second_stage: crate::iterative::StageOverrides,
    /// Where they came from.
    pub source: SettingsSource,
}

/// The settings for inference with the checkpoint `dir`, as `dualpose eval` takes them:
/// `[infer]`, `[refine]` and `[iterative]` of `config` when given, else of the run folder's
/// `config.toml`, with the refinement loss the checkpoint was trained with
/// ([`Config::checkpoint_refine_config`]); the defaults when there is neither.
pub fn frame_settings(dir: &Path, config: Option<&Config>) -> Result<FrameSettings> {
    if let Some(config) = config {
        return Ok(FrameSettings {
            infer: config.infer_config(),
            refine: config.checkpoint_refine_config(dir)?,
            second_stage: config.iterative.test_overrides(),
            source: SettingsSource::Given,
        });
    }
    let path = checkpoint::run_folder(dir).join("config.toml");
    if path.is_file() {
        let config = Config::load(&path, &[])?;
        return Ok(FrameSettings {
            infer: config.infer_config(),
            refine: config.refine_config(config.optim.training_loss()),
            second_stage: config.iterative.test_overrides(),
            source: SettingsSource::RunFolder(path),
        });
    }
    Ok(FrameSettings {
        infer: InferConfig::default(),
        refine: RefineConfig::default(),
        second_stage: Default::default(),
        source: SettingsSource::Defaults,
    })
}

/// A checkpoint opened for frames, as `dualpose infer` and Python's `Predictor` use it: the
/// model behind the seam, the settings it predicts with ([`frame_settings`]) and its run's
/// class names ([`checkpoint::run_classes`]). The refiner and the second stage load when first
/// asked for ([`FramePredictor::prepare`]).
pub struct FramePredictor {
    /// The checkpoint folder.
    pub dir: PathBuf,
    /// The settings inference applies.
    pub settings: FrameSettings,
    /// The model.
    pub model: crate::predict::LoadedModel,
    /// The run's `(class id, name)` pairs.
    pub class_names: Vec<(u8, String)>,
}

impl FramePredictor {
    /// Opens `checkpoint` (a checkpoint folder, its `model.bpk`, or a run folder) on `device`
    /// with the settings of `config`, else of its run folder.
    pub fn open(
        checkpoint: &Path,
        config: Option<&Config>,
        device: &burn::tensor::Device,
    ) -> Result<Self> {
        let dir = checkpoint::resolve(checkpoint)?;
        let settings = frame_settings(&dir, config)?;
        let model = crate::predict::LoadedModel::load(&dir, device, settings.infer, None)?;
        let class_names = checkpoint::run_classes(&dir)?;
        Ok(Self {
            dir,
            settings,
            model,
            class_names,
        })
    }

    /// Loads the refiner when `refine` names the option asking for it, and the second stage
    /// when `iterative` does, unless they are loaded already (both are DualPoseNet's; the
    /// names appear in the error for a VI-Net checkpoint).
    pub fn prepare(&mut self, refine: Option<&str>, iterative: Option<&str>) -> Result<()> {
        if let Some(what) = refine {
            let predictor = self.model.dualposenet(what)?;
            if predictor.refiner.is_none() {
                predictor.load_refiner(&self.dir, self.settings.refine)?;
            }
        }
        if let Some(what) = iterative {
            let predictor = self.model.dualposenet(what)?;
            if predictor.second.is_none() {
                predictor.load_second_stage(&self.dir, self.settings.second_stage)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualpose_model::loss::Loss;

    #[test]
    fn settings_come_from_the_given_config_then_the_run_folder() {
        let run = tempfile::tempdir().expect("temporary folder");
        let dir = run.path().join("checkpoints").join("step-00000010");
        std::fs::create_dir_all(&dir).expect("folders");
        let defaults = frame_settings(&dir, None).expect("defaults");
        assert_eq!(defaults.source, SettingsSource::Defaults);
        assert_eq!(
            (defaults.infer, defaults.refine),
            (InferConfig::default(), RefineConfig::default())
        );

        let text =
            "[optim]\nloss = \"l2\"\n[refine]\nmax_iters = 7\nlr = 2e-6\n[infer]\npasses = 2\n";
        std::fs::write(run.path().join("config.toml"), text).expect("config");
        let FrameSettings {
            infer,
            refine,
            second_stage,
            source,
        } = frame_settings(&dir, None).expect("run folder");
        assert_eq!(
            source,
            SettingsSource::RunFolder(run.path().join("config.toml"))
        );
        assert_eq!((infer.passes, refine.max_iters, refine.lr), (2, 7, 2e-6));
        assert_eq!(refine.loss, Loss::l2(), "the checkpoint's training loss");
        assert_eq!(
            second_stage.iterations,
            Some(2),
            "the [iterative] test settings"
        );

        let given = Config::parse("[refine]\nmax_iters = 3\n", &[]).expect("config");
        let settings = frame_settings(&dir, Some(&given)).expect("given");
        assert_eq!(
            (settings.source, settings.refine.max_iters),
            (SettingsSource::Given, 3)
        );
        assert_eq!(
            settings.refine.loss,
            Loss::l2(),
            "the given [refine] settings, with the loss the checkpoint was trained with"
        );

        std::fs::write(run.path().join("config.toml"), "[refine]\nmax_iter = 7\n").expect("bad");
        let err = frame_settings(&dir, None)
            .expect_err("unknown key")
            .to_string();
        assert!(err.contains("config.toml"), "{err}");
    }
}
