//! A checkpoint on the instance-level datasets: YCB-Video (ADD-S AUC, ADD(-S) AUC, < 2 cm) and
//! LineMOD (ADD, ADD-S for eggbox and glue, below 10 % of the diameter).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dualpose_data::instance::masked_pixels;
use dualpose_data::nocs::read_image_list;
use dualpose_eval::instance::RigidPose;
use dualpose_eval::instance_report::{
    InstanceEvaluator, InstanceReport, ObjectModel, Protocol, Truth, write_summary,
};
use dualpose_geometry::similarity::Similarity;

use super::unreadable::Unreadable;
use super::{EvalRequest, EvalSummary, Variant};
use crate::config::{LinemodTest, TestSection, YcbTest};
use crate::error::{Context, Result, TrainError, fail};
use crate::predict::{PoseEstimator, Prediction, object_rng};
use crate::progress::Progress;

/// The options of `dualpose eval` that only NOCS splits have are refused on instance-level
/// splits, rather than silently ignored.
pub fn refuse_nocs_options(request: &EvalRequest) -> Result<()> {
    let given: Vec<&str> = [
        (request.variants, "--variants"),
        (request.baseline.is_some(), "--baseline"),
        (request.gt_masks, "--gt-masks"),
        (request.overwrite, "--overwrite"),
    ]
    .into_iter()
    .filter_map(|(on, name)| on.then_some(name))
    .collect();
    if !given.is_empty() {
        fail!(
            "{} apply to NOCS test splits only: a YCB-Video or LineMOD split evaluates the explicit pose (the refined one with --refine, the second stage's with --iterative) on its ground-truth or configured masks, and always recomputes",
            given.join(", ")
        );
    }
    Ok(())
}

/// The evaluators of every variant (in report order), filled object by object.
struct Collector {
    variants: Vec<(Variant, InstanceEvaluator)>,
}

impl Collector {
    fn new(variants: &[Variant], protocol: Protocol) -> Self {
        Self {
            variants: variants
                .iter()
                .map(|&v| (v, InstanceEvaluator::new(protocol)))
                .collect(),
        }
    }

    /// Records an object: `estimates` gives the pose of each variant (`None`: a miss).
    fn record(&mut self, object: &Truth, estimates: impl Fn(Variant) -> Option<Similarity>) {
        for (variant, evaluator) in &mut self.variants {
            evaluator.add(object, estimates(*variant).as_ref());
        }
    }

    /// Records an object whose mask has no pixel with depth (a miss of every variant).
    fn record_lost(&mut self, object: &Truth) {
        for (_, evaluator) in &mut self.variants {
            evaluator.add_lost(object);
        }
    }
}

/// The pose of `variant` in a prediction.
fn estimate(prediction: &Prediction, variant: Variant) -> Option<Similarity> {
    match variant {
        Variant::Explicit => prediction.explicit,
        Variant::Refined => prediction.refined,
        Variant::Iterative => prediction.iterative,
        Variant::RefinedIterative => prediction.refined_iterative,
        Variant::VINet => prediction.vinet,
        Variant::Implicit => prediction.implicit,
        Variant::Pca => None,
    }
    .map(|e| e.pose)
}

/// The frame prefix of a YCB list entry, with or without the leading `data/`.
fn find_prefix(root: &Path, entry: &str) -> Option<PathBuf> {
    let prefix = dualpose_data::ycb::find_frame(root, entry);
    dualpose_data::ycb::frame_paths(&prefix)[0]
        .is_file()
        .then_some(prefix)
}

/// One evaluation of a YCB-Video or LineMOD test split.
pub struct InstanceEval<'a> {
    /// The network.
    pub predictor: &'a dyn PoseEstimator,
    /// The variants, in report order.
    pub variants: &'a [Variant],
    /// Only the first N frames.
    pub limit: Option<usize>,
    /// Seed of the points' sampling (mixed with the frame and object index).
    pub seed: u64,
    /// What to do with a frame that cannot be read (`data.on_error`).
    pub policy: dualpose_data::check::FramePolicy,
}

impl InstanceEval<'_> {
    /// Evaluates `test`, writing a report per variant into `out` and the variants side by side
    /// in `summary.{md,json}` (ending with the frames that could not be read, if any).
    pub fn evaluate(
        &self,
        test: &TestSection,
        out: &Path,
        progress: &dyn Progress,
    ) -> Result<EvalSummary> {
        let protocol = match test {
            TestSection::Linemod(_) => Protocol::Linemod,
            _ => Protocol::Ycb,
        };
        let mut collector = Collector::new(self.variants, protocol);
        let unreadable = match test {
            TestSection::Linemod(split) => self.linemod(split, &mut collector, progress)?,
            TestSection::Ycb(split) => self.ycb(split, &mut collector, progress)?,
            TestSection::Nocs(_) => fail!("a NOCS split is evaluated by evaluate::nocs"),
        };
        let note = unreadable.finish(out)?;
        let mut tables = Vec::new();
        let mut reports = Vec::new();
        for (variant, evaluator) in &collector.variants {
            let report = evaluator.finish();
            let dir = out.join(variant.name());
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            report.write(&dir, variant.name())?;
            tables.push((*variant, format!("== {variant} ==\n{}", report.table())));
            reports.push((variant.name(), report));
        }
        let named: Vec<(&str, &InstanceReport)> = reports.iter().map(|(n, r)| (*n, r)).collect();
        let mut summary = write_summary(out, &named)?;
        if !note.is_empty() {
            summary.push_str(&note);
            dualpose_data::write_atomically(&out.join("summary.md"), summary.as_bytes())?;
        }
        Ok(EvalSummary {
            out: out.to_path_buf(),
            tables,
            summary,
        })
    }
}

/// The LineMOD objects of a split with their model points, annotations and diameters.
struct LinemodObjects {
    models: BTreeMap<u32, ObjectModel>,
    gts: BTreeMap<u32, BTreeMap<u32, Vec<dualpose_data::linemod::LinemodPose>>>,
    diameters: BTreeMap<u32, f64>,
}

impl LinemodObjects {
    /// Loads every object of the split; an object missing from `models_info.yml` is an error.
    fn load(split: &LinemodTest, objects: &[u32]) -> Result<Self> {
        let info_path = split.root.join("models/models_info.yml");
        let info = dualpose_data::linemod::read_models_info(&info_path)?;
        let mut loaded = Self {
            models: BTreeMap::new(),
            gts: BTreeMap::new(),
            diameters: BTreeMap::new(),
        };
        for &obj in objects {
            let Some(model_info) = info.get(&obj) else {
                fail!(
                    "{}: object {obj} has no entry, so its diameter (the 10 % rule) is unknown",
                    info_path.display()
                );
            };
            loaded.diameters.insert(obj, model_info.diameter / 1000.0);
            let ply = dualpose_data::linemod::model_path(&split.root, obj);
            let points = dualpose_data::ply::read_ply_vertices(&ply)?
                .into_iter()
                .map(|p| p / 1000.0)
                .collect();
            let model = ObjectModel::new(points)
                .ok_or_else(|| TrainError::invalid(format!("{}: no vertices", ply.display())))?;
            loaded.models.insert(obj, model);
            let gt = dualpose_data::linemod::object_dir(&split.root, obj).join("gt.yml");
            loaded
                .gts
                .insert(obj, dualpose_data::linemod::read_gt(&gt)?);
        }
        Ok(loaded)
    }
}

impl InstanceEval<'_> {
    fn linemod(
        &self,
        split: &LinemodTest,
        collector: &mut Collector,
        progress: &dyn Progress,
    ) -> Result<Unreadable> {
        let objects = if split.objects.is_empty() {
            dualpose_geometry::datasets::linemod::OBJECTS.to_vec()
        } else {
            split.objects.clone()
        };
        let mut frames = Vec::new();
        for &obj in &objects {
            let list =
                dualpose_data::linemod::object_dir(&split.root, obj).join(split.list.file_name());
            for f in dualpose_data::linemod::read_frame_list(&list)
                .with_context(|| format!("reading {}", list.display()))?
            {
                frames.push((obj, f));
            }
        }
        if let Some(n) = self.limit {
            frames.truncate(n);
        }
        let used: Vec<u32> = objects
            .iter()
            .copied()
            .filter(|o| frames.iter().any(|f| f.0 == *o))
            .collect();
        let known = LinemodObjects::load(split, &used)?;
        let mut unreadable = Unreadable::new(self.policy, frames.len(), &split.root);
        let task = progress.task("eval", "frames");
        for (k, &(obj, frame_id)) in frames.iter().enumerate() {
            if let Err(e) = self.linemod_frame(split, &known, k, obj, frame_id, collector) {
                let [color, ..] =
                    dualpose_data::linemod::frame_paths(&split.root, obj, frame_id, split.segnet);
                let frame = format!("{obj:02}/{frame_id:04}");
                unreadable.frame_failed(e, &frame, &color, || {
                    let truth = known.truth(obj, frame_id);
                    truth.is_some_and(|t| {
                        collector.record(&t.truth(&known), |_| None);
                        true
                    })
                })?;
            }
            task.update(k + 1, frames.len(), "");
        }
        Ok(unreadable)
    }

    /// Predicts LineMOD frame `frame_id` of object `obj` (position `k` in the split) and
    /// records it.
    fn linemod_frame(
        &self,
        split: &LinemodTest,
        known: &LinemodObjects,
        k: usize,
        obj: u32,
        frame_id: u32,
        collector: &mut Collector,
    ) -> Result<()> {
        let truth = known.truth(obj, frame_id).ok_or_else(|| {
            TrainError::invalid(format!(
                "object {obj} frame {frame_id}: no annotation in gt.yml"
            ))
        })?;
        let frame = dualpose_data::linemod::read_frame(&split.root, obj, frame_id, split.segnet)?;
        let pixels = masked_pixels(
            &frame.color,
            &frame.depth,
            |i| frame.mask[i],
            None,
            &dualpose_geometry::datasets::linemod::CAMERA,
        );
        if pixels.points.is_empty() {
            collector.record_lost(&truth.truth(known));
            return Ok(());
        }
        let prediction = self.predictor.predict_one(
            &pixels,
            u8::try_from(obj).ok(),
            object_rng(self.seed, k, 0),
        )?;
        collector.record(&truth.truth(known), |v| estimate(&prediction, v));
        Ok(())
    }
}

/// The annotation of one LineMOD test frame.
struct LinemodTruth {
    obj: u32,
    name: String,
    gt: RigidPose,
}

impl LinemodTruth {
    /// The scored object, with the model and diameter of `known`.
    fn truth<'k>(&'k self, known: &'k LinemodObjects) -> Truth<'k> {
        Truth {
            name: &self.name,
            model: &known.models[&self.obj],
            gt: self.gt,
            symmetric: dualpose_geometry::datasets::Dataset::Linemod.is_symmetric(self.obj),
            diameter: Some(known.diameters[&self.obj]),
        }
    }
}

impl LinemodObjects {
    /// The annotation of object `obj` in frame `frame_id`, when `gt.yml` has one.
    fn truth(&self, obj: u32, frame_id: u32) -> Option<LinemodTruth> {
        let pose = self
            .gts
            .get(&obj)?
            .get(&frame_id)?
            .iter()
            .find(|a| a.obj_id == obj)?;
        Some(LinemodTruth {
            obj,
            name: format!("{obj:02}"),
            gt: RigidPose {
                rotation: pose.rotation,
                translation: pose.translation_mm / 1000.0,
            },
        })
    }
}

/// PoseCNN's segmentation of keyframe `k` (`NNNNNN.mat` by position in the list), when the
/// split names its folder.
fn posecnn_segmentation(
    split: &YcbTest,
    k: usize,
    frame: &dualpose_data::ycb::YcbFrame,
) -> Result<Option<dualpose_data::ycb::PosecnnSegmentation>> {
    if split.posecnn.as_os_str().is_empty() {
        return Ok(None);
    }
    let path = dualpose_data::ycb::posecnn_path(&split.root, &split.posecnn, k);
    let (w, h) = (frame.color.width as usize, frame.color.height as usize);
    Ok(Some(dualpose_data::ycb::read_posecnn(&path, w, h)?))
}

/// The class names of a frame's objects, loading the model of each class on first use.
fn frame_models<'c>(
    split: &YcbTest,
    classes: &'c [String],
    meta: &dualpose_data::ycb::YcbMeta,
    prefix: &Path,
    models: &mut BTreeMap<u8, ObjectModel>,
) -> Result<Vec<&'c String>> {
    let mut names = Vec::with_capacity(meta.objects.len());
    for object in &meta.objects {
        let c = object.class_index;
        let Some(name) = classes.get(usize::from(c).wrapping_sub(1)) else {
            fail!("{}: class index {c} beyond classes.txt", prefix.display());
        };
        if let std::collections::btree_map::Entry::Vacant(slot) = models.entry(c) {
            let path = dualpose_data::ycb::model_points_path(&split.root, &split.models, name);
            let points = dualpose_data::ycb::read_points_xyz(&path)?;
            slot.insert(
                ObjectModel::new(points)
                    .ok_or_else(|| TrainError::invalid(format!("{}: no points", path.display())))?,
            );
        }
        names.push(name);
    }
    Ok(names)
}

/// The models and class names of a YCB-Video split, loaded as frames name them.
struct YcbModels {
    classes: Vec<String>,
    models: BTreeMap<u8, ObjectModel>,
}

impl InstanceEval<'_> {
    fn ycb(
        &self,
        split: &YcbTest,
        collector: &mut Collector,
        progress: &dyn Progress,
    ) -> Result<Unreadable> {
        let list = split.root.join(&split.list);
        let mut frames =
            read_image_list(&list).with_context(|| format!("reading {}", list.display()))?;
        if let Some(n) = self.limit {
            frames.truncate(n);
        }
        let mut known = YcbModels {
            classes: dualpose_data::ycb::read_classes(&split.root.join(&split.classes))?,
            models: BTreeMap::new(),
        };
        let mut unreadable = Unreadable::new(self.policy, frames.len(), &split.root);
        let task = progress.task("eval", "frames");
        for (k, entry) in frames.iter().enumerate() {
            if let Err(e) = self.ycb_frame(split, k, entry, &mut known, collector) {
                let prefix = dualpose_data::ycb::find_frame(&split.root, entry);
                let [color, .., meta] = dualpose_data::ycb::frame_paths(&prefix);
                unreadable.frame_failed(e, entry, &color, || {
                    ycb_misses(split, &meta, &prefix, &mut known, collector).is_ok()
                })?;
            }
            task.update(k + 1, frames.len(), "");
        }
        Ok(unreadable)
    }

    /// Predicts YCB-Video keyframe `entry` (position `k` in the list) and records its objects.
    fn ycb_frame(
        &self,
        split: &YcbTest,
        k: usize,
        entry: &str,
        known: &mut YcbModels,
        collector: &mut Collector,
    ) -> Result<()> {
        let prefix = find_prefix(&split.root, entry).ok_or_else(|| {
            TrainError::not_found(
                split.root.join(entry),
                format!("frame `{entry}` not found under {}", split.root.display()),
            )
        })?;
        let frame = dualpose_data::ycb::read_frame(&prefix)?;
        let segmentation = posecnn_segmentation(split, k, &frame)?;
        let intrinsics = dualpose_data::ycb::frame_intrinsics(&frame.meta, entry, &prefix)?;
        let names = frame_models(
            split,
            &known.classes,
            &frame.meta,
            &prefix,
            &mut known.models,
        )?;
        // The mask from PoseCNN's label image when given (inside DenseFusion's crop box of the
        // class's first roi), else the ground truth's; a class PoseCNN did not detect is a miss.
        // The detected objects of the frame are predicted together.
        let labels = segmentation.as_ref().map_or(&frame.label, |seg| &seg.label);
        let detected: Vec<usize> = (0..frame.meta.objects.len())
            .filter(|&j| {
                let c = u32::from(frame.meta.objects[j].class_index);
                segmentation
                    .as_ref()
                    .is_none_or(|seg| seg.classes.contains(&c))
            })
            .collect();
        let (width, height) = (frame.color.width as usize, frame.color.height as usize);
        let pixels: Vec<_> = detected
            .iter()
            .map(|&j| {
                let c = frame.meta.objects[j].class_index;
                let area = segmentation
                    .as_ref()
                    .and_then(|seg| seg.roi_of(u32::from(c)))
                    .and_then(|roi| dualpose_data::densefusion::roi_box(roi, width, height));
                masked_pixels(
                    &frame.color,
                    &frame.depth,
                    |i| labels[i] == c && area.is_none_or(|a| a.contains(i % width, i / width)),
                    None,
                    &intrinsics,
                )
            })
            .collect();
        let mut rngs: Vec<_> = detected
            .iter()
            .map(|&j| object_rng(self.seed, k, j))
            .collect();
        // The label of each object, which a network with an object input reads (DenseFusion's
        // object index from the segmentation).
        let classes: Vec<Option<u8>> = detected
            .iter()
            .map(|&j| Some(frame.meta.objects[j].class_index))
            .collect();
        let mut predictions = self
            .predictor
            .predict_objects(&pixels, &classes, &mut rngs)?
            .into_iter();
        for (j, (object, name)) in frame.meta.objects.iter().zip(names).enumerate() {
            let found = if detected.contains(&j) {
                predictions.next()
            } else {
                None
            };
            let scored = ycb_truth(object, name, &known.models);
            collector.record(&scored, |v| found.as_ref().and_then(|p| estimate(p, v)));
        }
        Ok(())
    }
}

/// The scored object of a YCB-Video meta entry.
fn ycb_truth<'m>(
    object: &dualpose_data::ycb::YcbObject,
    name: &'m str,
    models: &'m BTreeMap<u8, ObjectModel>,
) -> Truth<'m> {
    let c = object.class_index;
    Truth {
        name,
        model: &models[&c],
        gt: RigidPose {
            rotation: object.rotation,
            translation: object.translation,
        },
        symmetric: dualpose_geometry::datasets::Dataset::Ycb.is_symmetric(u32::from(c)),
        diameter: None,
    }
}

/// Records every object of a keyframe whose images cannot be read as a miss, from its
/// `-meta.mat`; an error when the meta cannot be read either.
fn ycb_misses(
    split: &YcbTest,
    meta_path: &Path,
    prefix: &Path,
    known: &mut YcbModels,
    collector: &mut Collector,
) -> Result<()> {
    let meta = dualpose_data::ycb::read_meta(meta_path)?;
    let names = frame_models(split, &known.classes, &meta, prefix, &mut known.models)?;
    for (object, name) in meta.objects.iter().zip(names) {
        collector.record(&ycb_truth(object, name, &known.models), |_| None);
    }
    Ok(())
}
