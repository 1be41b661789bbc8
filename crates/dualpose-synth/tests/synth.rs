//! End-to-end checks of generated datasets, read back through the dataset readers.

use std::path::{Path, PathBuf};

use dualpose_data::instance::{PipelineConfig, instance_pixels, observe, pose_from_coord, targets};
use dualpose_data::nocs::{
    BACKGROUND_ID, CAMERA_DEPTH_SENTINEL, Frame, FramePaths, ModelRef, Style, read_bbox_extents,
    read_depth, read_detections, read_image_list, read_label, read_obj, read_real_extents,
};
use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::rotation::geodesic_angle;
use dualpose_geometry::similarity::Similarity;
use dualpose_synth::{SynthConfig, SynthError, generate};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("dualpose-synth-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn small(style: Style, images: usize, seed: u64) -> SynthConfig {
    let mut config = SynthConfig::new(style, images, seed);
    config.views_per_scene = 3;
    config.train_models = 2;
    config.test_models = 1;
    config.threads = 2;
    config
}

fn frames(root: &Path, style: Style) -> Vec<PathBuf> {
    let (data, lists) = match style {
        Style::Camera => (
            "CAMERA",
            ["train_list.txt", "holdout_list.txt", "val_list.txt"],
        ),
        Style::Real => (
            "Real",
            ["train_list.txt", "holdout_list.txt", "test_list.txt"],
        ),
    };
    lists
        .iter()
        .flat_map(|l| read_image_list(&root.join(data).join(l)).unwrap())
        .map(|relative| root.join(data).join(relative))
        .collect()
}

/// Every labelled instance's pixels satisfy p = s R (nocs - 0.5) + t, and RANSAC-Umeyama of the
/// coordinate map against the depth points recovers the stored pose.
fn check_poses(root: &Path, style: Style) -> usize {
    let intrinsics = style.intrinsics();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut checked = 0;
    for prefix in frames(root, style) {
        let paths = FramePaths::new(&prefix);
        assert!(paths.complete(), "{} incomplete", prefix.display());
        let frame = Frame::read(&paths).unwrap();
        let labels = read_label(&paths.label).unwrap();
        for label in &labels {
            let meta = frame
                .meta
                .iter()
                .find(|m| i64::from(m.instance_id) == label.instance_id)
                .expect("labelled instance in meta");
            assert_eq!(i64::from(meta.class_id), label.class_id);
            assert_eq!(meta.model.name(), label.model);
            let pixels = instance_pixels(&frame, meta.instance_id, &intrinsics);
            if pixels.len() < 64 {
                continue;
            }
            let mut residual = 0.0;
            for (p, c) in pixels.points.iter().zip(&pixels.nocs) {
                let m = Vector3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]))
                    .add_scalar(-0.5);
                residual += (label.scale * (label.rotation * m) + label.translation - p).norm();
            }
            residual /= pixels.len() as f64;
            assert!(
                residual < 2e-3,
                "{}: mean residual {residual} m",
                prefix.display()
            );
            let fit = pose_from_coord(&pixels, &mut rng).unwrap();
            let angle = geodesic_angle(&fit.similarity.rotation, &label.rotation).to_degrees();
            let shift = (fit.similarity.translation - label.translation).norm();
            assert!(
                angle < 1.0,
                "{}: rotation error {angle} deg",
                prefix.display()
            );
            assert!(
                shift < 2e-3,
                "{}: translation error {shift} m",
                prefix.display()
            );
            assert!((fit.similarity.scale / label.scale - 1.0).abs() < 0.01);
            // The instance pipeline: network input, and the same targets from the label pose and
            // from the coordinate-map alignment.
            let observed = observe(&pixels, &PipelineConfig::default(), &mut rng).unwrap();
            assert_eq!(observed.points.len(), 1024);
            assert_eq!(observed.dis.len(), 64 * 64);
            let class = meta.class_id;
            let extents = label.size.expect("size key");
            let label_pose = Similarity {
                scale: label.scale,
                rotation: label.rotation,
                translation: label.translation,
            };
            let symmetric = dualpose_geometry::symmetry::Symmetry::nocs(
                dualpose_geometry::datasets::Dataset::Nocs.is_symmetric(u32::from(class)),
            );
            let from_label = targets(&label_pose, &extents, &symmetric, &observed.centroid)
                .expect("label targets");
            let from_fit = targets(&fit.similarity, &extents, &symmetric, &observed.centroid)
                .expect("fit targets");
            let q_gap = (0..4)
                .map(|k| (from_label.quaternion[k] - from_fit.quaternion[k]).abs())
                .fold(0.0f32, f32::max);
            assert!(
                q_gap < 0.01,
                "{}: quaternion targets differ by {q_gap}",
                prefix.display()
            );
            let t_gap = (0..3)
                .map(|k| (from_label.translation[k] - from_fit.translation[k]).abs())
                .fold(0.0f32, f32::max);
            assert!(t_gap < 2e-3);
            let pose = label.pose.expect("poses key");
            assert!((pose[(3, 3)] - 1.0).abs() < 1e-12 && pose[(3, 0)] == 0.0);
            checked += 1;
        }
    }
    checked
}

#[test]
fn camera_frames_agree_with_labels_and_model_files() {
    let dir = TempDir::new("camera");
    let summary = generate(&small(Style::Camera, 9, 11), &dir.0, &|_, _| {}).unwrap();
    assert_eq!(summary.images, [6, 0, 3]);
    assert!(summary.instances[1..].iter().sum::<usize>() >= 9);
    assert!(check_poses(&dir.0, Style::Camera) >= 6);

    // Test frames use unseen models; every meta model has its files, with the CAMERA z flip.
    let prefix = dir.0.join("CAMERA/val/00000/0000");
    let frame = Frame::read(&FramePaths::new(&prefix)).unwrap();
    for entry in frame.meta.iter().filter(|e| e.class_id > 0) {
        let ModelRef::Camera { synset, model_id } = &entry.model else {
            panic!("CAMERA meta has 4 columns");
        };
        let model_dir = dir.0.join("obj_models/val").join(synset).join(model_id);
        assert!(
            !dir.0
                .join("obj_models/train")
                .join(synset)
                .join(model_id)
                .exists()
        );
        let extents = read_bbox_extents(&model_dir.join("bbox.txt")).unwrap();
        assert!((extents.norm() - 1.0).abs() < 1e-4);
        let mesh = read_obj(&model_dir.join("model.obj"), true).unwrap();
        assert!(mesh.triangles.len() > 20);
    }
    // CAMERA depth: objects only, the sentinel elsewhere.
    let raw = read_depth(&FramePaths::new(&prefix).depth, false).unwrap();
    for (d, id) in raw.millimetres.iter().zip(&frame.mask.ids) {
        assert_eq!(*id == BACKGROUND_ID, *d == CAMERA_DEPTH_SENTINEL);
    }
    // The segmentation results hold the ground-truth masks as detections.
    let detections = read_detections(
        &dir.0
            .join("segmentation_results/CAMERA25/results_val_00000_0000.pkl"),
    )
    .unwrap();
    assert_eq!(
        detections.image_path.as_deref(),
        Some("data/CAMERA/val/00000/0000")
    );
    assert_eq!((detections.height, detections.width), (480, 640));
    let labels = read_label(&FramePaths::new(&prefix).label).unwrap();
    assert_eq!(detections.detections.len(), labels.len());
    for (det, label) in detections.detections.iter().zip(&labels) {
        assert_eq!(det.class_id, label.class_id);
        assert_eq!(det.score, 1.0);
        let from_mask: Vec<bool> = frame
            .mask
            .ids
            .iter()
            .map(|&i| i64::from(i) == label.instance_id)
            .collect();
        assert_eq!(det.mask, from_mask);
        assert_eq!(det.bbox, label.bbox);
    }
    let gt_rts = detections.dict.get("gt_RTs").unwrap().as_array().unwrap();
    assert_eq!(gt_rts.shape, vec![labels.len(), 4, 4]);
    let sheet = dir.0.join("sheet.png");
    dualpose_synth::preview::contact_sheet(&prefix, &sheet, 2).unwrap();
    let image = dualpose_data::png_io::read_png(&sheet).unwrap();
    assert_eq!((image.width, image.height, image.channels), (640, 480, 3));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.0.join("synth.json")).unwrap()).unwrap();
    assert_eq!(manifest["config"]["style"], "camera");
    assert_eq!(manifest["summary"]["images"][2], 3);
}

#[test]
fn real_frames_see_the_table_and_carry_model_extents() {
    let dir = TempDir::new("real");
    let mut config = small(Style::Real, 6, 4);
    config.detection_noise = true;
    generate(&config, &dir.0, &|_, _| {}).unwrap();
    assert!(check_poses(&dir.0, Style::Real) >= 4);
    let prefix = dir.0.join("Real/train/scene_1/0000");
    let frame = Frame::read(&FramePaths::new(&prefix)).unwrap();
    let table_depth = frame
        .mask
        .ids
        .iter()
        .zip(&frame.depth.millimetres)
        .filter(|(id, d)| **id == BACKGROUND_ID && **d > 0)
        .count();
    assert!(table_depth > 10_000, "REAL depth should include the table");
    for label in read_label(&FramePaths::new(&prefix).label).unwrap() {
        let extents = read_real_extents(
            &dir.0
                .join(format!("obj_models/real_train/{}.txt", label.model)),
        )
        .unwrap();
        let size = label.size.unwrap();
        assert!((extents - size / size.norm()).norm() < 1e-4);
    }
    // Noisy detections are still readable, with scores below 1.
    let detections = read_detections(
        &dir.0
            .join("segmentation_results/REAL275/results_test_scene_1_0000.pkl"),
    )
    .unwrap();
    assert!(detections.detections.iter().all(|d| d.score < 1.0));
}

#[test]
fn output_does_not_depend_on_threads_and_nothing_is_overwritten() {
    let one = TempDir::new("one");
    let two = TempDir::new("two");
    let mut config = small(Style::Camera, 3, 21);
    config.threads = 1;
    generate(&config, &one.0, &|_, _| {}).unwrap();
    config.threads = 2;
    generate(&config, &two.0, &|_, _| {}).unwrap();
    for name in [
        "0000_color.png",
        "0001_depth.png",
        "0002_coord.png",
        "0001_label.pkl",
        "0002_meta.txt",
    ] {
        let a = std::fs::read(one.0.join("CAMERA/train/00000").join(name)).unwrap();
        let b = std::fs::read(two.0.join("CAMERA/train/00000").join(name)).unwrap();
        assert!(a == b, "{name} differs between 1 and 2 threads");
    }
    let before = std::fs::read(one.0.join("synth.json")).unwrap();
    match generate(&config, &one.0, &|_, _| {}) {
        Err(SynthError::OutputNotEmpty { path }) => assert_eq!(path, one.0),
        other => panic!("expected a refusal, got {other:?}"),
    }
    assert_eq!(std::fs::read(one.0.join("synth.json")).unwrap(), before);
}

#[test]
fn an_objects_seed_keeps_the_nocs_models_in_new_scenes() {
    let model_files = |root: &Path| -> Vec<(PathBuf, Vec<u8>)> {
        let mut out = Vec::new();
        let mut stack = vec![root.join("obj_models")];
        while let Some(dir) = stack.pop() {
            for entry in std::fs::read_dir(&dir).expect("read_dir") {
                let path = entry.expect("entry").path();
                if path.is_dir() {
                    stack.push(path);
                } else {
                    let bytes = std::fs::read(&path).expect("read");
                    out.push((path.strip_prefix(root).expect("under").to_path_buf(), bytes));
                }
            }
        }
        out.sort();
        out
    };
    let dir = TempDir::new("objects-seed");
    let run = |name: &str, seed: u64, objects: Option<u64>| {
        let mut config = small(Style::Real, 3, seed);
        config.objects_seed = objects;
        let root = dir.0.join(name);
        generate(&config, &root, &|_, _| {}).expect("generate");
        root
    };
    let (a, b, c) = (
        run("a", 1, Some(5)),
        run("b", 2, Some(5)),
        run("c", 1, Some(6)),
    );
    assert!(!model_files(&a).is_empty());
    assert_eq!(
        model_files(&a),
        model_files(&b),
        "the objects seed draws the models"
    );
    assert_ne!(model_files(&a), model_files(&c));
    let colour = |root: &Path| {
        std::fs::read(FramePaths::new(&frames(root, Style::Real)[0]).color).expect("frame")
    };
    assert_ne!(colour(&a), colour(&b), "the seed draws the scenes");
}
