//! The YCB-style and LineMOD-style datasets, read back through the project's readers: the
//! values must equal what scipy's `loadmat` and PyYAML decoded from the same files
//! (`scripts/make_synth_instance_fixture.py` wrote `tests/fixtures/synth/expected.json`), and
//! every annotated pose must put the observed depth points onto the object's model points.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dualpose_data::instance::masked_pixels;
use dualpose_data::{linemod, ycb};
use dualpose_geometry::datasets::Dataset;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_synth::{SynthConfig, generate_instance_level};
use serde_json::Value;

fn expected() -> Value {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/synth/expected.json");
    serde_json::from_str(&std::fs::read_to_string(&path).expect("fixture")).expect("json")
}

/// The settings of the fixture script (`YCB_ARGS`, `LINEMOD_ARGS`).
fn config(images: usize, views: usize) -> SynthConfig {
    let mut config = SynthConfig::new(dualpose_data::nocs::Style::Camera, images, 7);
    config.views_per_scene = views;
    config.threads = 2;
    config
}

fn numbers(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(items) => items.iter().flat_map(numbers).collect(),
        Value::Number(n) => vec![n.as_f64().expect("number")],
        other => panic!("not a number: {other}"),
    }
}

fn close(a: &[f64], b: &[f64], tolerance: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tolerance)
}

/// Median distance from the observed points, mapped into the model frame by the pose, to the
/// nearest model point.
fn median_fit(
    points: &[Vector3<f64>],
    model: &[Vector3<f64>],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
) -> f64 {
    let mut d: Vec<f64> = points
        .iter()
        .map(|p| {
            let m = rotation.transpose() * (p - translation);
            model
                .iter()
                .map(|q| (q - m).norm())
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

#[test]
fn ycb_frames_decode_as_scipy_decodes_them_and_the_poses_fit_the_depth() {
    let dir = tempfile::tempdir().expect("temp");
    let root = dir.path().join("ycb");
    let summary =
        generate_instance_level(Dataset::Ycb, &config(4, 2), &root, &|_, _| {}).expect("synth");
    let expected = &expected()["ycb"];
    let classes = ycb::read_classes(&root.join("image_sets/classes.txt")).expect("classes");
    assert_eq!(
        Value::from(classes.clone()),
        expected["classes"],
        "classes.txt"
    );
    for o in &summary.objects {
        assert_eq!(
            Dataset::Ycb.is_symmetric(u32::from(o.label)),
            o.symmetric,
            "{}",
            o.name
        );
        assert_eq!(classes[usize::from(o.label) - 1], o.name);
    }
    let frames = expected["frames"].as_object().expect("frames");
    assert_eq!(frames.len(), 4);
    let mut fitted = 0;
    for (entry, want) in frames {
        let prefix = ycb::find_frame(&root, entry);
        let frame = ycb::read_frame(&prefix).expect("frame");
        let meta = &frame.meta;
        let classes: Vec<f64> = meta
            .objects
            .iter()
            .map(|o| f64::from(o.class_index))
            .collect();
        assert_eq!(classes, numbers(&want["cls_indexes"]), "{entry}");
        assert_eq!(
            meta.factor_depth,
            want["factor_depth"].as_f64().expect("factor")
        );
        let k = meta.intrinsics.expect("intrinsic_matrix");
        let k_rows = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
        assert!(close(&k_rows, &numbers(&want["intrinsic_matrix"]), 1e-12));
        let poses = want["poses"].as_array().expect("poses");
        for (object, pose) in meta.objects.iter().zip(poses) {
            // scipy gives each pose as 3 rows of [R | t].
            let mut rows = Vec::new();
            for r in 0..3 {
                rows.extend((0..3).map(|c| object.rotation[(r, c)]));
                rows.push(object.translation[r]);
            }
            assert!(close(&rows, &numbers(pose), 1e-12), "{entry}: {rows:?}");
            let name =
                &dualpose_geometry::datasets::ycb::CLASSES[usize::from(object.class_index) - 1];
            let model = ycb::read_points_xyz(&root.join("models").join(name).join("points.xyz"))
                .expect("points");
            let pixels = masked_pixels(
                &frame.color,
                &frame.depth,
                |i| frame.label[i] == object.class_index,
                None,
                &k,
            );
            if pixels.len() < 200 {
                continue;
            }
            let fit = median_fit(
                &pixels.points,
                &model,
                &object.rotation,
                &object.translation,
            );
            assert!(fit < 0.006, "{entry} {name}: median distance {fit} m");
            fitted += 1;
        }
    }
    assert!(fitted >= 4, "only {fitted} objects had enough pixels");
}

#[test]
fn linemod_files_decode_as_pyyaml_decodes_them_and_the_poses_fit_the_depth() {
    let dir = tempfile::tempdir().expect("temp");
    let root: PathBuf = dir.path().join("linemod");
    let summary = generate_instance_level(Dataset::Linemod, &config(10, 10), &root, &|_, _| {})
        .expect("synth");
    let expected = expected()["linemod"].clone();
    let info = linemod::read_models_info(&root.join("models/models_info.yml")).expect("info");
    assert_eq!(info.len(), summary.objects.len());
    for o in &summary.objects {
        assert_eq!(
            Dataset::Linemod.is_symmetric(u32::from(o.label)),
            o.symmetric,
            "{}",
            o.name
        );
    }
    let mut fitted = 0;
    for (id, want) in expected.as_object().expect("objects") {
        let obj: u32 = id.parse().expect("id");
        let diameter = want["diameter"].as_f64().expect("diameter");
        assert!(
            (info[&obj].diameter - diameter).abs() < 1e-9,
            "object {obj}"
        );
        let folder = linemod::object_dir(&root, obj);
        let gt = linemod::read_gt(&folder.join("gt.yml")).expect("gt");
        let cams = linemod::read_info(&folder.join("info.yml")).expect("info.yml");
        let mut lists = BTreeMap::new();
        for split in ["train", "test"] {
            let ids = linemod::read_frame_list(&folder.join(format!("{split}.txt"))).expect("list");
            lists.insert(split, ids.iter().map(|&f| f64::from(f)).collect::<Vec<_>>());
        }
        assert_eq!(
            lists["train"],
            numbers(&want["lists"]["train"]),
            "object {obj}"
        );
        assert_eq!(
            lists["test"],
            numbers(&want["lists"]["test"]),
            "object {obj}"
        );
        let model: Vec<Vector3<f64>> =
            dualpose_data::ply::read_ply_vertices(&root.join(format!("models/obj_{obj:02}.ply")))
                .expect("ply")
                .into_iter()
                .map(|p| p / 1000.0)
                .collect();
        for (frame, annotations) in &gt {
            let want_frame = &want["gt"][frame.to_string()][0];
            let a = &annotations[0];
            let r: Vec<f64> = (0..9).map(|k| a.rotation[(k / 3, k % 3)]).collect();
            assert!(close(&r, &numbers(&want_frame["cam_R_m2c"]), 1e-12));
            let t = [a.translation_mm.x, a.translation_mm.y, a.translation_mm.z];
            assert!(close(&t, &numbers(&want_frame["cam_t_m2c"]), 1e-9));
            assert_eq!(
                f64::from(a.obj_id),
                want_frame["obj_id"].as_f64().expect("id")
            );
            let (k, scale) = cams[frame];
            assert_eq!(scale, 1.0);
            let k_rows = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
            assert!(close(
                &k_rows,
                &numbers(&want["cam_K"][frame.to_string()]),
                1e-12
            ));
            let images = linemod::read_frame(&root, obj, *frame, false).expect("frame");
            let pixels = masked_pixels(&images.color, &images.depth, |i| images.mask[i], None, &k);
            if pixels.len() < 200 {
                continue;
            }
            let fit = median_fit(
                &pixels.points,
                &model,
                &a.rotation,
                &(a.translation_mm / 1000.0),
            );
            assert!(
                fit < 0.006,
                "object {obj} frame {frame}: median distance {fit} m"
            );
            fitted += 1;
        }
    }
    assert!(fitted >= 8, "only {fitted} frames had enough pixels");
}

#[test]
fn a_category_level_dataset_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().expect("temp");
    let root: PathBuf = dir.path().join("nocs");
    let err = generate_instance_level(Dataset::Nocs, &config(2, 1), &root, &|_, _| {})
        .expect_err("NOCS is category level");
    assert!(
        matches!(&err, dualpose_synth::SynthError::Config(m) if m.contains("category level")),
        "{err}"
    );
    assert!(!root.exists(), "nothing written");
}

/// Every file under `dir` whose path (relative to `root`) passes `keep`, with its bytes, in
/// path order.
fn files_under(root: &std::path::Path, keep: &dyn Fn(&str) -> bool) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("read_dir") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let rel = path
                .strip_prefix(root)
                .expect("under root")
                .display()
                .to_string();
            if keep(&rel) {
                out.push((rel, std::fs::read(&path).expect("read")));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn the_objects_seed_draws_the_objects_and_the_seed_the_scenes() {
    let dir = tempfile::tempdir().expect("temp");
    let generate = |name: &str, seed: u64, objects: Option<u64>| {
        let root = dir.path().join(name);
        let mut c = config(4, 2);
        c.seed = seed;
        c.objects_seed = objects;
        generate_instance_level(Dataset::Ycb, &c, &root, &|_, _| {}).expect("synth");
        root
    };
    let models = |root: &PathBuf| files_under(&root.join("models"), &|_| true);
    let frames = |root: &PathBuf| files_under(&root.join("data"), &|p| p.ends_with("-color.png"));
    let base = generate("base", 7, None);
    let same = generate("same", 7, Some(7));
    let scenes = generate("scenes", 8, Some(7));
    let objects = generate("objects", 7, Some(8));
    assert_eq!(
        files_under(&base, &|p| p != "synth.json"),
        files_under(&same, &|p| p != "synth.json"),
        "an objects seed equal to the seed changes nothing"
    );
    assert!(!models(&base).is_empty() && !frames(&base).is_empty());
    assert_eq!(models(&base), models(&scenes), "same objects in new scenes");
    assert_ne!(frames(&base), frames(&scenes), "new scenes");
    let (a, b) = (models(&base), models(&objects));
    assert_eq!(
        a.iter().map(|(p, _)| p).collect::<Vec<_>>(),
        b.iter().map(|(p, _)| p).collect::<Vec<_>>(),
        "the same objects by name"
    );
    assert!(
        a.iter().zip(&b).any(|((_, x), (_, y))| x != y),
        "other shapes for another objects seed"
    );
    let manifest: Value =
        serde_json::from_slice(&std::fs::read(scenes.join("synth.json")).expect("synth.json"))
            .expect("json");
    assert_eq!(manifest["config"]["objects_seed"], 7);
    let plain: Value =
        serde_json::from_slice(&std::fs::read(base.join("synth.json")).expect("synth.json"))
            .expect("json");
    assert!(
        plain["config"].get("objects_seed").is_none(),
        "left out when not given"
    );
}

#[test]
fn the_colours_seed_recolours_the_same_shapes_in_the_same_scenes() {
    let dir = tempfile::tempdir().expect("temp");
    let generate = |name: &str, colours: Option<u64>| {
        let root = dir.path().join(name);
        let mut c = config(4, 2);
        c.colours_seed = colours;
        generate_instance_level(Dataset::Ycb, &c, &root, &|_, _| {}).expect("synth");
        root
    };
    let models = |root: &PathBuf| files_under(&root.join("models"), &|_| true);
    let frames = |root: &PathBuf| files_under(&root.join("data"), &|p| p.ends_with("-color.png"));
    let depths = |root: &PathBuf| files_under(&root.join("data"), &|p| p.ends_with("-depth.png"));
    let base = generate("base", None);
    let recoloured = generate("recoloured", Some(5));
    assert_eq!(models(&base), models(&recoloured), "the same shapes");
    assert_eq!(
        depths(&base),
        depths(&recoloured),
        "in the same scenes and views"
    );
    assert_ne!(frames(&base), frames(&recoloured), "other colours");
    let manifest: Value =
        serde_json::from_slice(&std::fs::read(recoloured.join("synth.json")).expect("synth.json"))
            .expect("json");
    assert_eq!(manifest["config"]["colours_seed"], 5);
    // A NOCS style draws colours per scene: refused before anything is written.
    let mut nocs = config(4, 2);
    nocs.colours_seed = Some(5);
    let out = dir.path().join("nocs");
    let err = dualpose_synth::generate_style(
        dualpose_synth::SynthStyle::Nocs(dualpose_data::nocs::Style::Camera),
        &nocs,
        &out,
        &|_, _| {},
    )
    .expect_err("refused");
    assert!(err.to_string().contains("colours_seed"), "{err}");
    assert!(!out.exists());
}
