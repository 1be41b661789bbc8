//! The readers of user files never panic: on arbitrary bytes (property tests) and on every
//! truncation of a valid file they return a value or an error, and an error names the file.

use std::path::{Path, PathBuf};

use dualpose_data::DataError;
use dualpose_data::{linemod, mat, nocs, ply, png_io, ycb};
use proptest::prelude::*;

/// A reader of one kind of file, its output dropped.
type Reader = fn(&Path) -> Result<(), DataError>;

/// Every reader of a single user file, with a file name of its kind.
fn readers() -> Vec<(&'static str, Reader)> {
    vec![
        ("x_color.png", |p| nocs::read_color(p).map(drop)),
        ("x_depth.png", |p| nocs::read_depth(p, true).map(drop)),
        ("x_mask.png", |p| nocs::read_mask(p).map(drop)),
        ("x_coord.png", |p| nocs::read_coord(p).map(drop)),
        ("x.png", |p| png_io::read_png(p).map(drop)),
        ("x_meta.txt", |p| nocs::read_meta(p).map(drop)),
        ("bbox.txt", |p| nocs::read_bbox_extents(p).map(drop)),
        ("model.txt", |p| nocs::read_real_extents(p).map(drop)),
        ("model.obj", |p| nocs::read_obj(p, false).map(drop)),
        ("x_label.pkl", |p| nocs::read_label(p).map(drop)),
        ("results_x.pkl", |p| nocs::read_detections(p).map(drop)),
        ("train_list.txt", |p| nocs::read_image_list(p).map(drop)),
        ("obj_01.ply", |p| ply::read_ply_vertices(p).map(drop)),
        ("meta.mat", |p| mat::read_mat(p).map(drop)),
        ("x-meta.mat", |p| ycb::read_meta(p).map(drop)),
        ("classes.txt", |p| ycb::read_classes(p).map(drop)),
        ("points.xyz", |p| ycb::read_points_xyz(p).map(drop)),
        ("gt.yml", |p| linemod::read_gt(p).map(drop)),
        ("info.yml", |p| linemod::read_info(p).map(drop)),
        ("models_info.yml", |p| {
            linemod::read_models_info(p).map(drop)
        }),
        ("test.txt", |p| linemod::read_frame_list(p).map(drop)),
    ]
}

/// Writes `bytes` as `name` in `dir` and reads it with `read`: no panic, and an error names
/// the file.
fn check(dir: &Path, name: &str, read: Reader, bytes: &[u8]) -> Result<(), String> {
    let path = dir.join(name);
    std::fs::write(&path, bytes).map_err(|e| e.to_string())?;
    match read(&path) {
        Ok(()) => Ok(()),
        Err(e) if e.to_string().contains(&path.display().to_string()) => Ok(()),
        Err(e) => Err(format!("{name}: the error does not name the file: {e}")),
    }
}

fn fixture(relative: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(relative)
}

/// A label pickle and a segmentation-results pickle of one object, written by the writers
/// beside the readers.
fn nocs_pickles(dir: &Path) -> (PathBuf, PathBuf) {
    use dualpose_data::nocs::pickles::{
        AnnotatedObject, DetectedObject, label_value, segmentation_value, write_pickle,
    };
    use dualpose_geometry::similarity::Similarity;
    let object = AnnotatedObject {
        class_id: 6,
        instance_id: 1,
        model: "mug_1".into(),
        bbox: [1, 2, 4, 6],
        pose: Similarity {
            scale: 0.2,
            rotation: dualpose_geometry::rotation::rot_y(0.4),
            translation: dualpose_geometry::nalgebra::Vector3::new(0.1, -0.05, 0.8),
        },
        extents: [0.6, 0.5, 0.62],
        handle_visible: true,
    };
    let detection = DetectedObject {
        class_id: 6,
        score: 0.9,
        mask: (0..8 * 6).map(|i| i % 5 == 0).collect(),
    };
    let label = dir.join("valid_label.pkl");
    write_pickle(&label, &label_value(std::slice::from_ref(&object))).expect("label");
    let results = dir.join("valid_results.pkl");
    let value = segmentation_value("data/x".into(), 0, &[object], &[detection], 8, 6);
    write_pickle(&results, &value).expect("results");
    (label, results)
}

/// Valid files of each kind: committed fixtures and small files written here.
fn valid_files(dir: &Path) -> Vec<(&'static str, Vec<u8>)> {
    let png = dir.join("valid.png");
    let pixels: Vec<u8> = (0..8 * 6 * 3).map(|i| (i * 7 % 251) as u8).collect();
    png_io::write_png_u8(&png, 8, 6, 3, &pixels).expect("a PNG");
    let mask = dir.join("mask.png");
    let ids: Vec<u8> = (0..8 * 6).map(|i| [255, 1, 2][i % 3]).collect();
    png_io::write_png_u8(&mask, 8, 6, 1, &ids).expect("a mask");
    let depth = dir.join("depth.png");
    let mm: Vec<u16> = (0..8 * 6).map(|i| 400 + i as u16).collect();
    png_io::write_png_u16(&depth, 8, 6, &mm).expect("a depth map");
    let read = |p: PathBuf| std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let (label, detections) = nocs_pickles(dir);
    vec![
        ("x_color.png", read(png.clone())),
        ("x_mask.png", read(mask)),
        ("x_depth.png", read(depth)),
        ("x_coord.png", read(png)),
        (
            "x_meta.txt",
            b"1 5 03642806 4b10ba8ce63b0b0186a9a02b78e2d058\n2 2 02880940 011328bb\n".to_vec(),
        ),
        ("bbox.txt", b"0.1 0.2 0.3\n-0.1 -0.2 -0.3\n".to_vec()),
        (
            "model.obj",
            b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".to_vec(),
        ),
        ("results_x.pkl", read(detections)),
        ("x_label.pkl", read(label)),
        (
            "train_list.txt",
            b"train/00000/0000\ntrain/00000/0001\n".to_vec(),
        ),
        ("obj_01.ply", read(fixture("linemod/obj_01.ply"))),
        ("meta.mat", read(fixture("ycb/meta_compressed.mat"))),
        ("x-meta.mat", read(fixture("ycb/meta_plain.mat"))),
        ("points.xyz", b"0.1 0.2 0.3\n0.4 0.5 0.6\n".to_vec()),
        ("gt.yml", read(fixture("linemod/gt.yml"))),
        ("info.yml", read(fixture("linemod/info.yml"))),
        ("models_info.yml", read(fixture("linemod/models_info.yml"))),
        ("test.txt", b"0\n1\n2\n".to_vec()),
    ]
}

#[test]
fn every_truncation_of_a_valid_file_is_read_or_refused_naming_it() {
    let dir = tempfile::tempdir().expect("temporary folder");
    let readers = readers();
    for (name, bytes) in valid_files(dir.path()) {
        let read = readers
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, r)| *r)
            .expect("a reader of every valid file");
        // At most ~400 cuts per file: every length of a small file, evenly spaced in a big one.
        let step = (bytes.len() / 400).max(1);
        for cut in (0..bytes.len()).step_by(step) {
            if let Err(message) = check(dir.path(), name, read, &bytes[..cut]) {
                panic!("cut at {cut} of {}: {message}", bytes.len());
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn arbitrary_bytes_are_refused_naming_the_file(
        bytes in proptest::collection::vec(any::<u8>(), 0..600),
    ) {
        let dir = tempfile::tempdir().expect("temporary folder");
        for (name, read) in readers() {
            let checked = check(dir.path(), name, read, &bytes);
            prop_assert!(checked.is_ok(), "{:?}", checked);
        }
    }

    #[test]
    fn valid_files_with_flipped_bytes_are_refused_naming_the_file(
        seed in any::<u64>(),
        flips in 1usize..8,
    ) {
        let dir = tempfile::tempdir().expect("temporary folder");
        let readers = readers();
        for (name, mut bytes) in valid_files(dir.path()) {
            if bytes.is_empty() {
                continue;
            }
            let mut state = seed;
            for _ in 0..flips {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let at = (state >> 33) as usize % bytes.len();
                bytes[at] ^= (state >> 13) as u8 | 1;
            }
            let read = readers.iter().find(|(n, _)| *n == name).map(|(_, r)| *r).expect("a reader");
            let checked = check(dir.path(), name, read, &bytes);
            prop_assert!(checked.is_ok(), "{:?}", checked);
        }
    }
}

/// A complete cache of three records in `dir`.
fn small_cache(dir: &Path) {
    use dualpose_data::cache::{CacheWriter, Manifest, Record, Skipped};
    use dualpose_data::instance::{Observed, Targets};
    let mut writer = CacheWriter::create(dir, 4, 8, 2).expect("cache");
    for r in 0..3u8 {
        let record = Record {
            class_id: r + 1,
            instance_id: 1,
            image: u32::from(r),
            observed: Observed {
                dis: vec![0.1; 16],
                rgb: vec![0.2; 48],
                points: vec![[0.01, 0.02, 0.03]; 8],
                colours: vec![[0.1, -0.2, 0.3]; 8],
                centroid: Default::default(),
                pixel_count: 100,
            },
            targets: Some(Targets {
                translation: [0.0; 3],
                size: [0.1, 0.2, 0.3],
                quaternion: [1.0, 0.0, 0.0, 0.0],
            }),
        };
        writer.push(&record).expect("record");
    }
    let manifest = Manifest {
        format: 0,
        config_hash: "test".into(),
        grid: 0,
        n_points: 0,
        record_bytes: 0,
        record_form: Default::default(),
        shards: Vec::new(),
        images: vec!["a".into(), "b".into(), "c".into()],
        classes: Vec::new(),
        skipped: Skipped::default(),
        warnings: Vec::new(),
        incomplete: Vec::new(),
        unreadable: Vec::new(),
        source: serde_json::Value::Null,
    };
    writer.finish(manifest).expect("manifest");
}

/// Opens the cache in `dir` and reads every record: no panic, and an error names a file of it.
fn read_cache(dir: &Path) -> Result<(), String> {
    use dualpose_data::cache::Cache;
    let named = |e: DataError| {
        let text = e.to_string();
        if text.contains(&dir.display().to_string()) {
            Ok(())
        } else {
            Err(format!(
                "the error does not name a file of the cache: {text}"
            ))
        }
    };
    let cache = match Cache::open(dir) {
        Ok(cache) => cache,
        Err(e) => return named(e),
    };
    for record in cache.records() {
        if let Err(e) = record {
            return named(e);
        }
    }
    Ok(())
}

#[test]
fn damaged_cache_manifests_and_shards_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().expect("temporary folder");
    let cache = dir.path().join("cache");
    small_cache(&cache);
    read_cache(&cache).expect("the intact cache reads");
    for name in ["manifest.json", "shard-00000.bin", "shard-00001.bin"] {
        let path = cache.join(name);
        let original = std::fs::read(&path).expect("a cache file");
        for cut in 0..original.len() {
            std::fs::write(&path, &original[..cut]).expect("write");
            if let Err(message) = read_cache(&cache) {
                panic!("{name} cut at {cut} of {}: {message}", original.len());
            }
        }
        for at in (0..original.len()).step_by((original.len() / 64).max(1)) {
            let mut bytes = original.clone();
            bytes[at] ^= 0x5a;
            std::fs::write(&path, &bytes).expect("write");
            if let Err(message) = read_cache(&cache) {
                panic!("{name} flipped at {at}: {message}");
            }
        }
        std::fs::write(&path, &original).expect("restore");
    }
}

#[test]
fn a_shard_cut_short_under_an_open_cache_is_an_error_naming_it() {
    use dualpose_data::cache::Cache;
    let dir = tempfile::tempdir().expect("temporary folder");
    let cache_dir = dir.path().join("cache");
    small_cache(&cache_dir);
    let cache = Cache::open(&cache_dir).expect("open");
    assert_eq!(
        cache.get(2).expect("the shard verified and read").class_id,
        3
    );
    // Another process truncates the second shard while this one trains on it (under a memory
    // map, a record past the new end reads as zeros or, a page further, is a SIGBUS).
    let shard = cache_dir.join("shard-00001.bin");
    let file = std::fs::OpenOptions::new()
        .write(true)
        .open(&shard)
        .expect("shard");
    file.set_len(64).expect("truncate");
    let err = cache
        .get(2)
        .expect_err("a record past the new end")
        .to_string();
    assert!(err.contains("shard-00001.bin"), "{err}");
    // Records of the intact shard still read.
    assert_eq!(cache.get(1).expect("intact shard").class_id, 2);
}

#[test]
fn the_pickle_writers_write_what_the_readers_read() {
    let dir = tempfile::tempdir().expect("temporary folder");
    let (label, results) = nocs_pickles(dir.path());
    let objects = nocs::read_label(&label).expect("label");
    assert_eq!(objects.len(), 1);
    let o = &objects[0];
    assert_eq!(
        (o.class_id, o.instance_id, o.model.as_str()),
        (6, 1, "mug_1")
    );
    assert_eq!(o.bbox, [1, 2, 4, 6]);
    assert!((o.scale - 0.2).abs() < 1e-6);
    assert!((o.translation.z - 0.8).abs() < 1e-6);
    let expected = dualpose_geometry::rotation::rot_y(0.4);
    assert!((o.rotation - expected).norm() < 1e-6);
    let detections = nocs::read_detections(&results).expect("results");
    assert_eq!((detections.width, detections.height), (8, 6));
    assert_eq!(detections.detections.len(), 1);
    assert_eq!(detections.image_path.as_deref(), Some("data/x"));
    let d = &detections.detections[0];
    assert_eq!(
        (d.class_id, d.bbox),
        (6, [0, 0, 6, 8]),
        "rows 0..6, columns 0..8"
    );
    assert!((d.score - 0.9).abs() < 1e-6);
    let expected: Vec<bool> = (0..8 * 6).map(|i| i % 5 == 0).collect();
    assert_eq!(d.mask, expected);
}
