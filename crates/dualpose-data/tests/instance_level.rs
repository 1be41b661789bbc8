//! YCB-Video and LineMOD readers on fixtures written by scipy and PyYAML
//! (`scripts/make_ycb_linemod_fixtures.py`) and on small frames written here.

use std::path::{Path, PathBuf};

use dualpose_data::DataError;
use dualpose_data::check::{ProblemKind, SplitCheck, check_split};
use dualpose_data::linemod::{self, read_frame_list, read_gt, read_info, read_models_info};
use dualpose_data::mat::{parse_mat, read_mat};
use dualpose_data::ply::read_ply_vertices;
use dualpose_data::png_io::{write_png_u8, write_png_u16};
use dualpose_data::ycb::{
    self, frame_intrinsics, read_classes, read_meta, read_points_xyz, read_posecnn,
};

fn fixtures(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn expected(name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixtures(name).join("expected.json")).unwrap())
        .unwrap()
}

fn matrix(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .flat_map(|row| row.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
        .collect()
}

struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("dualpose-il-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn scipy_mat_files_compressed_and_plain() {
    let e = expected("ycb");
    let meta = read_meta(&fixtures("ycb").join("meta_compressed.mat")).unwrap();
    assert_eq!(
        meta.objects
            .iter()
            .map(|o| o.class_index)
            .collect::<Vec<_>>(),
        vec![1, 5]
    );
    let r = matrix(&e["compressed"]["rotation_1"]);
    for row in 0..3 {
        for col in 0..3 {
            assert!((meta.objects[1].rotation[(row, col)] - r[3 * row + col]).abs() < 1e-12);
        }
    }
    assert!((meta.objects[1].translation.z - 0.95).abs() < 1e-12);
    assert_eq!(meta.factor_depth, 10000.0);
    let k = meta.intrinsics.unwrap();
    assert!((k.fx - 1066.778).abs() < 1e-9 && (k.cy - 241.3109).abs() < 1e-9);
    // Column-major: center(1, 0) = 120.
    let vars = read_mat(&fixtures("ycb").join("meta_compressed.mat")).unwrap();
    assert_eq!(vars["center"].at(&[1, 0]), Some(120.0));
    assert!(
        !vars.contains_key("note") && !vars.contains_key("cells") && !vars.contains_key("info")
    );

    let plain = read_meta(&fixtures("ycb").join("meta_plain.mat")).unwrap();
    assert_eq!(plain.objects.len(), 1);
    assert_eq!(plain.objects[0].class_index, 21);
    let r = matrix(&e["plain"]["rotation_0"]);
    assert!((plain.objects[0].rotation[(2, 1)] - r[7]).abs() < 1e-12);
    assert!(plain.intrinsics.is_none());
    // A class index no 8-bit label image holds is an error naming the file.
    let err = read_meta(&fixtures("ycb").join("meta_class300.mat"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("meta_class300.mat") && err.contains("class index 300"),
        "{err}"
    );
    // Without intrinsics in the meta, the camera comes from the video the entry names; an entry
    // that names none is an error naming the frame, never a silent camera 1.
    let prefix = Path::new("/ycb/data_syn/000001");
    let k = frame_intrinsics(&plain, "data/0048/000001", prefix).unwrap();
    assert_eq!(k, dualpose_geometry::datasets::ycb::CAMERA_1);
    let k = frame_intrinsics(&plain, "0072/000001", prefix).unwrap();
    assert_eq!(k, dualpose_geometry::datasets::ycb::CAMERA_2);
    let err = frame_intrinsics(&plain, "data_syn/000001", prefix)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("/ycb/data_syn/000001") && err.contains("intrinsic_matrix"),
        "{err}"
    );
    assert_eq!(
        frame_intrinsics(&meta, "data_syn/000001", prefix).unwrap(),
        k_of(&meta)
    );
}

fn k_of(meta: &dualpose_data::ycb::YcbMeta) -> dualpose_geometry::camera::Intrinsics {
    meta.intrinsics.expect("the fixture has intrinsic_matrix")
}

#[test]
fn bad_mat_files_are_errors() {
    let bytes = std::fs::read(fixtures("ycb").join("meta_compressed.mat")).unwrap();
    for cut in [10, 130, bytes.len() - 5] {
        assert!(parse_mat(&bytes[..cut]).is_err(), "cut at {cut}");
    }
    let mut hdf = bytes.clone();
    hdf[..8].copy_from_slice(b"\x89HDF\r\n\x1a\n");
    assert!(parse_mat(&hdf).unwrap_err().contains("v7.3"));
    let mut flipped = bytes.clone();
    flipped[126..128].copy_from_slice(b"XX");
    assert!(parse_mat(&flipped).unwrap_err().contains("not a MAT v5"));
    // Mutations never panic.
    for i in (128..bytes.len()).step_by(7) {
        let mut m = bytes.clone();
        m[i] ^= 0x5a;
        let _ = parse_mat(&m);
    }
    let dir = TempDir::new("mat");
    let plain = std::fs::read(fixtures("ycb").join("meta_plain.mat")).unwrap();
    // Without the poses variable: the error names it and the file.
    let path = dir.0.join("x-meta.mat");
    std::fs::write(&path, &plain[..128]).unwrap();
    let err = read_meta(&path).unwrap_err().to_string();
    assert!(
        err.contains("x-meta.mat") && err.contains("cls_indexes"),
        "{err}"
    );
}

#[test]
fn posecnn_segmentations_read_row_major_and_refuse_other_sizes() {
    let path = fixtures("ycb").join("posecnn_000000.mat");
    let seg = read_posecnn(&path, 48, 48).unwrap();
    assert_eq!(seg.classes, [1, 3]);
    assert_eq!(seg.boxes, [[8.0, 8.0, 40.0, 40.0], [40.0, 0.0, 48.0, 4.0]]);
    assert_eq!(seg.roi_of(3), Some([40.0, 0.0, 48.0, 4.0]));
    assert_eq!(seg.roi_of(2), None);
    assert_eq!(seg.label.len(), 48 * 48);
    // Class 3 fills rows 0..4 of columns 40..48: the MATLAB column-major order is undone.
    assert_eq!(seg.label[2 * 48 + 45], 3);
    assert_eq!(seg.label[45 * 48 + 2], 0);
    assert_eq!(seg.label[20 * 48 + 20], 1);
    assert_eq!(seg.label.iter().filter(|&&v| v == 1).count(), 32 * 32);
    let err = read_posecnn(&path, 640, 480).unwrap_err().to_string();
    assert!(
        err.contains("posecnn_000000.mat") && err.contains("480 x 640"),
        "{err}"
    );
    let meta = fixtures("ycb").join("meta_plain.mat");
    let err = read_posecnn(&meta, 48, 48).unwrap_err().to_string();
    assert!(err.contains("missing variable `labels`"), "{err}");
}

#[test]
fn ycb_frames_classes_and_points() {
    let dir = TempDir::new("ycb");
    let prefix = dir.0.join("data/0048/000001");
    std::fs::create_dir_all(prefix.parent().unwrap()).unwrap();
    let [color, depth, label, meta] = ycb::frame_paths(&prefix);
    write_png_u8(&color, 2, 2, 3, &[9; 12]).unwrap();
    write_png_u16(&depth, 2, 2, &[10000, 0, 5000, 12345]).unwrap();
    write_png_u8(&label, 2, 2, 1, &[0, 1, 5, 5]).unwrap();
    std::fs::copy(fixtures("ycb").join("meta_compressed.mat"), &meta).unwrap();
    let frame = ycb::read_frame(&prefix).unwrap();
    assert_eq!(frame.depth.millimetres, vec![1000, 0, 500, 1235]);
    assert_eq!(frame.label, vec![0, 1, 5, 5]);
    // Object 5's pixels through the shared instance pipeline.
    let pixels = dualpose_data::instance::masked_pixels(
        &frame.color,
        &frame.depth,
        |i| frame.label[i] == 5,
        None,
        &dualpose_geometry::datasets::ycb::CAMERA_1,
    );
    assert_eq!(pixels.pixels, vec![(1, 0), (1, 1)]);
    assert!((pixels.points[1].z - 1.235).abs() < 1e-12);
    assert_eq!(
        dualpose_geometry::datasets::ycb::camera_of_video(48),
        dualpose_geometry::datasets::ycb::CAMERA_1
    );
    assert_eq!(
        dualpose_geometry::datasets::ycb::camera_of_video(60),
        dualpose_geometry::datasets::ycb::CAMERA_2
    );
    write_png_u8(&depth, 2, 2, 1, &[0; 4]).unwrap();
    assert!(
        ycb::read_frame(&prefix)
            .unwrap_err()
            .to_string()
            .contains("16-bit")
    );

    let classes = dir.0.join("classes.txt");
    std::fs::write(&classes, "002_master_chef_can\n003_cracker_box\n\n").unwrap();
    assert_eq!(read_classes(&classes).unwrap().len(), 2);
    let xyz = dir.0.join("points.xyz");
    std::fs::write(&xyz, "0.1 0.2 0.3\n-0.1 0 1e-2\n").unwrap();
    assert_eq!(read_points_xyz(&xyz).unwrap()[1].z, 0.01);
    std::fs::write(&xyz, "0.1 0.2\n").unwrap();
    assert!(
        read_points_xyz(&xyz)
            .unwrap_err()
            .to_string()
            .contains("line 1")
    );
}

#[test]
fn linemod_annotations_models_and_frames() {
    let e = expected("linemod");
    let gt = read_gt(&fixtures("linemod").join("gt.yml")).unwrap();
    assert_eq!(gt.len(), 2);
    let first = &gt[&0][0];
    assert_eq!(first.obj_id, 1);
    let r = matrix(&e["rotation_0"]);
    assert!(
        (first.rotation[(1, 2)] - r[5]).abs() < 1e-12,
        "row-major cam_R_m2c"
    );
    assert!((first.translation_mm.z - 1014.8770132).abs() < 1e-9);
    assert_eq!(first.bbox, [244, 150, 44, 58]);
    assert_eq!(
        gt[&1].iter().map(|p| p.obj_id).collect::<Vec<_>>(),
        vec![2, 6]
    );
    let info = read_info(&fixtures("linemod").join("info.yml")).unwrap();
    assert!((info[&1].0.fy - 573.57043).abs() < 1e-9 && info[&1].1 == 1.0);
    let models = read_models_info(&fixtures("linemod").join("models_info.yml")).unwrap();
    assert!((models[&10].diameter - 164.62758).abs() < 1e-9);
    assert!((models[&1].size.z - 91.769).abs() < 1e-9);
    let ascii = read_ply_vertices(&fixtures("linemod").join("obj_01.ply")).unwrap();
    let binary = read_ply_vertices(&fixtures("linemod").join("obj_02.ply")).unwrap();
    assert_eq!(ascii.len(), 3);
    for (a, b) in ascii.iter().zip(&binary) {
        assert!((a - b).norm() < 1e-4, "{a} vs {b}");
    }

    let dir = TempDir::new("linemod");
    let bad = dir.0.join("gt.yml");
    std::fs::write(
        &bad,
        "0:\n- cam_R_m2c: [1, 0, 0]\n  cam_t_m2c: [1, 2, 3]\n  obj_bb: [0, 0, 1, 1]\n  obj_id: 1\n",
    )
    .unwrap();
    let err = read_gt(&bad).unwrap_err().to_string();
    assert!(
        err.contains("gt.yml") && err.contains("cam_R_m2c") && err.contains("9 numbers"),
        "{err}"
    );
    // A key that is not a frame id, and the flow style of the original files.
    std::fs::write(&bad, "x:\n  cam_K: [1]\n").unwrap();
    let err = read_info(&bad).unwrap_err().to_string();
    assert!(err.contains("gt.yml") && err.contains('x'), "{err}");
    std::fs::write(
        &bad,
        "0: {cam_K: [1, 0, 2, 0, 3, 4, 0, 0, 1], depth_scale: 0.5}\n",
    )
    .unwrap();
    let flow = read_info(&bad).unwrap();
    assert_eq!((flow[&0].0.fy, flow[&0].0.cy, flow[&0].1), (3.0, 4.0, 0.5));

    // A frame folder: rgb, depth, mask (255 on all channels), the SegNet label.
    let obj = linemod::object_dir(&dir.0, 9);
    for sub in ["rgb", "depth", "mask"] {
        std::fs::create_dir_all(obj.join(sub)).unwrap();
    }
    write_png_u8(&obj.join("rgb/0004.png"), 2, 1, 3, &[1, 2, 3, 4, 5, 6]).unwrap();
    write_png_u16(&obj.join("depth/0004.png"), 2, 1, &[800, 0]).unwrap();
    write_png_u8(
        &obj.join("mask/0004.png"),
        2,
        1,
        3,
        &[255, 255, 255, 255, 0, 255],
    )
    .unwrap();
    let frame = linemod::read_frame(&dir.0, 9, 4, false).unwrap();
    assert_eq!(frame.mask, vec![true, false]);
    assert_eq!(frame.depth.millimetres, vec![800, 0]);
    let seg = dir.0.join("segnet_results/09_label");
    std::fs::create_dir_all(&seg).unwrap();
    write_png_u8(&seg.join("0004_label.png"), 2, 1, 1, &[0, 255]).unwrap();
    assert_eq!(
        linemod::read_frame(&dir.0, 9, 4, true).unwrap().mask,
        vec![false, true]
    );
    match linemod::read_frame(&dir.0, 9, 5, false) {
        Err(DataError::Missing { path }) => assert!(path.ends_with("rgb/0005.png")),
        other => panic!("{other:?}"),
    }
    let list = obj.join("test.txt");
    std::fs::write(&list, "0004\n0010\n").unwrap();
    assert_eq!(read_frame_list(&list).unwrap(), vec![4, 10]);
}

fn job(
    root: &Path,
    dataset: dualpose_data::prepare::DatasetKind,
    images: Vec<String>,
) -> dualpose_data::prepare::PrepareJob {
    use dualpose_data::prepare::{PipelineSettings, PoseSource, PrepareJob};
    PrepareJob {
        root: root.to_path_buf(),
        dataset,
        images,
        style: dualpose_data::nocs::Style::Camera,
        pose_source: PoseSource::Labels,
        pipeline: PipelineSettings {
            grid: 8,
            n_points: 16,
            min_points: 64,
        },
        composed_depth: false,
        seed: 0,
        shard_records: 8,
        threads: 2,
        policy: Default::default(),
        form: Default::default(),
    }
}

/// Checks the targets of a record against the instance-level pose and model box.
fn check_targets(
    record: &dualpose_data::cache::Record,
    rotation: dualpose_geometry::nalgebra::Matrix3<f64>,
    translation: dualpose_geometry::nalgebra::Vector3<f64>,
    centre: dualpose_geometry::nalgebra::Vector3<f64>,
    extents: dualpose_geometry::nalgebra::Vector3<f64>,
) {
    use dualpose_geometry::nalgebra::{Matrix3, Vector3};
    let t = record.targets.unwrap();
    let f = Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0));
    let expected_t = f * (translation + rotation * centre) - record.observed.centroid;
    for k in 0..3 {
        assert!(
            (f64::from(t.translation[k]) - expected_t[k]).abs() < 1e-5,
            "translation {k}"
        );
        assert!((f64::from(t.size[k]) - extents[k]).abs() < 1e-5, "size {k}");
    }
    let q = t.quaternion.map(f64::from);
    let r = dualpose_geometry::rotation::quat_wxyz_to_matrix(q);
    assert!((r - (f * rotation).transpose()).norm() < 1e-5);
}

#[test]
fn ycb_and_linemod_prepare_into_caches() {
    use dualpose_data::cache::Cache;
    use dualpose_data::prepare::{DatasetKind, prepare};
    use dualpose_geometry::nalgebra::Vector3;

    let dir = TempDir::new("prep");
    // YCB: one 16 x 16 frame where object 1 covers a 12 x 12 square; object 5 is not visible.
    let ycb_root = dir.0.join("ycb");
    let prefix = ycb_root.join("data/0048/000001");
    std::fs::create_dir_all(prefix.parent().unwrap()).unwrap();
    let [color, depth, label, meta_path] = ycb::frame_paths(&prefix);
    let inside = |i: usize| (2..14).contains(&(i / 16)) && (2..14).contains(&(i % 16));
    write_png_u8(&color, 16, 16, 3, &[100; 768]).unwrap();
    write_png_u16(
        &depth,
        16,
        16,
        &(0..256)
            .map(|i| if inside(i) { 8100 + i as u16 } else { 0 })
            .collect::<Vec<_>>(),
    )
    .unwrap();
    write_png_u8(
        &label,
        16,
        16,
        1,
        &(0..256).map(|i| u8::from(inside(i))).collect::<Vec<_>>(),
    )
    .unwrap();
    std::fs::copy(fixtures("ycb").join("meta_compressed.mat"), &meta_path).unwrap();
    std::fs::write(ycb_root.join("classes.txt"), "a\nb\nc\nd\ne\n").unwrap();
    std::fs::create_dir_all(ycb_root.join("models/a")).unwrap();
    std::fs::write(
        ycb_root.join("models/a/points.xyz"),
        "0.01 0.02 0.03\n0.11 -0.02 0.05\n0.03 0.1 -0.05\n",
    )
    .unwrap();
    let dataset = DatasetKind::Ycb {
        classes: "classes.txt".into(),
        models: "models".into(),
    };
    let built = prepare(
        &job(&ycb_root, dataset, vec!["data/0048/000001".into()]),
        &dir.0.join("ycb-cache"),
        &|_, _| {},
    )
    .unwrap();
    assert_eq!(built.manifest().len(), 1);
    assert_eq!(built.manifest().skipped.not_in_mask, 1);
    let record = Cache::open(&dir.0.join("ycb-cache"))
        .unwrap()
        .get(0)
        .unwrap();
    assert_eq!(record.class_id, 1);
    let meta = read_meta(&meta_path).unwrap();
    check_targets(
        &record,
        meta.objects[0].rotation,
        meta.objects[0].translation,
        Vector3::new(0.06, 0.04, 0.0),
        Vector3::new(0.10, 0.12, 0.10),
    );

    // LineMOD: object 1, frame 0, with the fixture annotation and model (mm).
    let lm_root = dir.0.join("linemod");
    let obj = linemod::object_dir(&lm_root, 1);
    for sub in ["rgb", "depth", "mask"] {
        std::fs::create_dir_all(obj.join(sub)).unwrap();
    }
    std::fs::copy(fixtures("linemod").join("gt.yml"), obj.join("gt.yml")).unwrap();
    std::fs::create_dir_all(lm_root.join("models")).unwrap();
    std::fs::copy(
        fixtures("linemod").join("obj_01.ply"),
        lm_root.join("models/obj_01.ply"),
    )
    .unwrap();
    write_png_u8(&obj.join("rgb/0000.png"), 16, 16, 3, &[50; 768]).unwrap();
    write_png_u16(&obj.join("depth/0000.png"), 16, 16, &[1000; 256]).unwrap();
    let mask: Vec<u8> = (0..256)
        .flat_map(|i| if inside(i) { [255; 3] } else { [0; 3] })
        .collect();
    write_png_u8(&obj.join("mask/0000.png"), 16, 16, 3, &mask).unwrap();
    let built = prepare(
        &job(&lm_root, DatasetKind::Linemod, vec!["01/0000".into()]),
        &dir.0.join("lm-cache"),
        &|_, _| {},
    )
    .unwrap();
    assert_eq!(built.manifest().len(), 1);
    let record = Cache::open(&dir.0.join("lm-cache"))
        .unwrap()
        .get(0)
        .unwrap();
    let gt = read_gt(&fixtures("linemod").join("gt.yml")).unwrap();
    let points = read_ply_vertices(&fixtures("linemod").join("obj_01.ply")).unwrap();
    let (lo, hi) = points
        .iter()
        .fold((points[0], points[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    check_targets(
        &record,
        gt[&0][0].rotation,
        gt[&0][0].translation_mm / 1000.0,
        (lo + hi) / 2000.0,
        (hi - lo) / 1000.0,
    );
    // A frame without an annotation of its object is an error naming gt.yml.
    let err = prepare(
        &job(&lm_root, DatasetKind::Linemod, vec!["01/0007".into()]),
        &dir.0.join("lm2"),
        &|_, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("gt.yml") && err.contains("frame 7"), "{err}");

    // The data check of both frames, then with defects planted.
    ycb_and_linemod_frames_are_checked(&ycb_root, &lm_root, &label);
}

/// The problems `check_split` finds in the frames of `job`, as (kind, file name).
fn problems(job: &dualpose_data::prepare::PrepareJob) -> Vec<(ProblemKind, String)> {
    let split = SplitCheck::of_job("train", job);
    let report = check_split(&split, 2, &|_, _| {}).unwrap();
    report
        .problems
        .iter()
        .flat_map(|k| k.first.iter())
        .map(|p| {
            let name = p.path.file_name().unwrap_or_default().to_string_lossy();
            (p.kind, name.into_owned())
        })
        .collect()
}

fn ycb_and_linemod_frames_are_checked(ycb_root: &Path, lm_root: &Path, label: &Path) {
    use dualpose_data::prepare::DatasetKind;
    let ycb = DatasetKind::Ycb {
        classes: "classes.txt".into(),
        models: "models".into(),
    };
    let frames = vec!["data/0048/000001".to_string(), "0048/000002".to_string()];
    let ycb_job = job(ycb_root, ycb, frames);
    // Class 5 (`e`) is in the meta (not visible) without a model: reported, though preparation
    // never needs it. The second entry is not there.
    assert_eq!(
        problems(&ycb_job),
        [
            (ProblemKind::MissingEntry, "000002".to_string()),
            (ProblemKind::MissingModel, "points.xyz".to_string()),
        ]
    );
    write_png_u8(label, 8, 8, 1, &[1; 64]).unwrap();
    assert!(problems(&ycb_job).contains(&(ProblemKind::SizeMismatch, "000001-label.png".into())));

    let lm_job = job(lm_root, DatasetKind::Linemod, vec!["01/0000".into()]);
    assert!(problems(&lm_job).is_empty());
    let depth = linemod::object_dir(lm_root, 1).join("depth/0000.png");
    let bytes = std::fs::read(&depth).unwrap();
    std::fs::write(&depth, &bytes[..bytes.len() - 12]).unwrap();
    std::fs::remove_file(lm_root.join("models/obj_01.ply")).unwrap();
    let broken = job(
        lm_root,
        DatasetKind::Linemod,
        vec!["01/0000".into(), "01/0003".into(), "1/x".into()],
    );
    let found = problems(&broken);
    for expected in [
        (ProblemKind::MissingEntry, "0003".to_string()),
        (ProblemKind::MissingEntry, "linemod".to_string()),
        (ProblemKind::Truncated, "0000.png".to_string()),
        (ProblemKind::MissingModel, "obj_01.ply".to_string()),
    ] {
        assert!(found.contains(&expected), "{expected:?} in {found:?}");
    }
}
