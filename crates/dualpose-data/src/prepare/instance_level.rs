//! The instance-level images of a preparation (YCB-Video, LineMOD): their objects' model facts,
//! read once per model ([`ModelBoxes`]), and one image's records.

use super::*;

/// A model's tight box: centre and extents in the model frame, metres.
type ModelBox = (Vector3<f64>, Vector3<f64>);

/// What the records of an instance-level object need from its model: its tight box and its
/// symmetry.
#[derive(Debug, Clone)]
struct ModelFacts {
    model_box: ModelBox,
    symmetry: Symmetry,
}

/// Instance-level models, read once per model: the facts the records need, and the cache's
/// [`CacheModels`] (written as `models.json`).
pub(super) struct ModelBoxes {
    known: Mutex<HashMap<String, Option<ModelFacts>>>,
    pub(super) models: Mutex<CacheModels>,
    pub(super) warnings: Mutex<Vec<String>>,
    classes: Vec<String>,
    seed: u64,
}

/// The object a record belongs to, as [`ModelBoxes::lookup`] needs it.
struct ObjectKey<'a> {
    /// The class id of the records (YCB class index, LineMOD object id).
    class_id: u8,
    /// The dataset's name of the object.
    name: &'a str,
    /// Whether the dataset calls it symmetric.
    symmetric: bool,
}

impl ModelBoxes {
    pub(super) fn new(classes: Vec<String>, seed: u64) -> Self {
        Self {
            known: Mutex::new(HashMap::new()),
            models: Mutex::new(CacheModels::default()),
            warnings: Mutex::new(Vec::new()),
            classes,
            seed,
        }
    }

    fn lookup(
        &self,
        object: &ObjectKey,
        read: impl FnOnce() -> Result<Vec<Vector3<f64>>, DataError>,
    ) -> Result<Option<ModelFacts>, DataError> {
        if let Ok(known) = self.known.lock()
            && let Some(found) = known.get(object.name)
        {
            return Ok(found.clone());
        }
        let points = match read() {
            Ok(p) => p,
            Err(DataError::Missing { .. }) => Vec::new(),
            Err(e) => return Err(e),
        };
        let found = dualpose_geometry::iou::tight_box(&points).map(|model_box| {
            let seed = self.seed ^ (u64::from(object.class_id) << 32);
            let model = CacheModel::new(object.name, &points, &model_box.0, object.symmetric, seed);
            self.note_symmetry(object, &model.symmetry);
            let symmetry = model.symmetry.clone();
            if let Ok(mut models) = self.models.lock() {
                models.models.insert(object.class_id, model);
            }
            ModelFacts {
                model_box,
                symmetry,
            }
        });
        if let Ok(mut known) = self.known.lock() {
            known.insert(object.name.to_string(), found.clone());
        }
        Ok(found)
    }

    /// Notes a symmetric object whose model shows no symmetry (its rotation targets stay plain).
    fn note_symmetry(&self, object: &ObjectKey, symmetry: &Symmetry) {
        if object.symmetric
            && !symmetry.is_symmetric()
            && let Ok(mut warnings) = self.warnings.lock()
        {
            warnings.push(format!(
                "{} (class {}) is symmetric in the dataset but its model has no rotational symmetry about its axes: its rotation targets are left as they are",
                object.name, object.class_id
            ));
        }
    }
}

/// A record from an instance-level ground truth (object to OpenCV camera, metres) and the model
/// facts: the pose is moved to the box centre and scaled by the box diagonal, as NOCS poses are,
/// and the rotation target is canonicalised by the model's symmetry.
#[allow(clippy::too_many_arguments)]
fn instance_record<R: rand::Rng + ?Sized>(
    pixels: &crate::instance::InstancePixels,
    config: &PipelineConfig,
    rotation: dualpose_geometry::nalgebra::Matrix3<f64>,
    translation: Vector3<f64>,
    model: &ModelFacts,
    class_id: u8,
    instance_id: u8,
    index: usize,
    skipped: &mut Skipped,
    rng: &mut R,
) -> Option<Record> {
    let (centre, extents) = model.model_box;
    let diagonal = extents.norm();
    if diagonal <= 0.0 {
        skipped.missing_model += 1;
        return None;
    }
    let observed = match observe(pixels, config, rng) {
        Ok(o) => o,
        Err(_) => {
            skipped.too_few_points += 1;
            return None;
        }
    };
    let pose = Similarity {
        scale: diagonal,
        rotation,
        translation: translation + rotation * centre,
    };
    let Some(t) = targets(
        &pose,
        &(extents / diagonal),
        &model.symmetry,
        &observed.centroid,
    ) else {
        skipped.degenerate_symmetry += 1;
        return None;
    };
    Some(Record {
        class_id,
        instance_id,
        image: index as u32,
        observed,
        targets: Some(t),
    })
}

pub(super) fn finish_image(mut records: Vec<Record>, mut skipped: Skipped) -> ImageOutcome {
    if records.is_empty() {
        skipped.empty_images = 1;
        records.clear();
    }
    ImageOutcome { records, skipped }
}

pub(super) fn prepare_ycb_image(
    job: &PrepareJob,
    boxes: &ModelBoxes,
    index: usize,
) -> Result<ImageOutcome, DataError> {
    let DatasetKind::Ycb { models, .. } = &job.dataset else {
        return Err(DataError::format(&job.root, "not a YCB job"));
    };
    let mut skipped = Skipped::default();
    let prefix = crate::ycb::find_frame(&job.root, &job.images[index]);
    if !crate::ycb::frame_paths(&prefix).iter().all(|p| p.is_file()) {
        skipped.incomplete_images = 1;
        return Ok(ImageOutcome {
            records: Vec::new(),
            skipped,
        });
    }
    let frame = crate::ycb::read_frame(&prefix)?;
    let intrinsics = crate::ycb::frame_intrinsics(&frame.meta, &job.images[index], &prefix)?;
    let config = PipelineConfig::from(job.pipeline);
    let mut rng = ChaCha8Rng::seed_from_u64(job.seed);
    rng.set_stream(index as u64);
    let mut records = Vec::new();
    for (k, object) in frame.meta.objects.iter().enumerate() {
        let Some(name) = boxes.classes.get(usize::from(object.class_index) - 1) else {
            return Err(DataError::format(
                &prefix,
                format!(
                    "class index {} beyond the {} classes",
                    object.class_index,
                    boxes.classes.len()
                ),
            ));
        };
        let class = object.class_index;
        if !frame.label.contains(&class) {
            skipped.not_in_mask += 1;
            continue;
        }
        let points_path = crate::ycb::model_points_path(&job.root, models, name);
        let key = ObjectKey {
            class_id: class,
            name,
            symmetric: Dataset::Ycb.is_symmetric(u32::from(class)),
        };
        let Some(model) = boxes.lookup(&key, || crate::ycb::read_points_xyz(&points_path))? else {
            skipped.missing_model += 1;
            continue;
        };
        let pixels = crate::instance::masked_pixels(
            &frame.color,
            &frame.depth,
            |i| frame.label[i] == class,
            None,
            &intrinsics,
        );
        records.extend(instance_record(
            &pixels,
            &config,
            object.rotation,
            object.translation,
            &model,
            class,
            u8::try_from(k + 1).unwrap_or(u8::MAX),
            index,
            &mut skipped,
            &mut rng,
        ));
    }
    Ok(finish_image(records, skipped))
}

pub(super) fn prepare_linemod_image(
    job: &PrepareJob,
    boxes: &ModelBoxes,
    index: usize,
) -> Result<ImageOutcome, DataError> {
    let entry = &job.images[index];
    let parsed = entry
        .split_once('/')
        .and_then(|(o, f)| Some((o.parse::<u8>().ok()?, f.parse::<u32>().ok()?)));
    let Some((obj_id, frame_id)) = parsed else {
        return Err(DataError::format(
            &job.root,
            format!("LineMOD image `{entry}` is not <object 1-255>/<frame>"),
        ));
    };
    let obj = u32::from(obj_id);
    let mut skipped = Skipped::default();
    let dir = crate::linemod::object_dir(&job.root, obj);
    let gt_path = dir.join("gt.yml");
    let gt = crate::linemod::read_gt(&gt_path)?;
    let Some(pose) = gt
        .get(&frame_id)
        .and_then(|p| p.iter().find(|a| a.obj_id == obj))
    else {
        return Err(DataError::format(
            &gt_path,
            format!("frame {frame_id} has no annotation of object {obj}"),
        ));
    };
    let frame = crate::linemod::read_frame(&job.root, obj, frame_id, false)?;
    let ply = crate::linemod::model_path(&job.root, obj);
    let name = format!("{obj:02}");
    let key = ObjectKey {
        class_id: obj_id,
        name: &name,
        symmetric: Dataset::Linemod.is_symmetric(obj),
    };
    // Model points are in millimetres.
    let Some(model) = boxes.lookup(&key, || {
        crate::ply::read_ply_vertices(&ply).map(|p| p.into_iter().map(|v| v / 1000.0).collect())
    })?
    else {
        skipped.missing_model += 1;
        return Ok(finish_image(Vec::new(), skipped));
    };
    let config = PipelineConfig::from(job.pipeline);
    let mut rng = ChaCha8Rng::seed_from_u64(job.seed);
    rng.set_stream(index as u64);
    let pixels = crate::instance::masked_pixels(
        &frame.color,
        &frame.depth,
        |i| frame.mask[i],
        None,
        &dualpose_geometry::datasets::linemod::CAMERA,
    );
    let records: Vec<Record> = instance_record(
        &pixels,
        &config,
        pose.rotation,
        pose.translation_mm / 1000.0,
        &model,
        obj_id,
        1,
        index,
        &mut skipped,
        &mut rng,
    )
    .into_iter()
    .collect();
    Ok(finish_image(records, skipped))
}
