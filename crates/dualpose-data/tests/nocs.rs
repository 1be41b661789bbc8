//! The NOCS readers on small hand-made files: every encoding and every rejection path.

use std::path::{Path, PathBuf};

use dualpose_data::nocs::{
    CAMERA_DEPTH_SENTINEL, DepthMap, Frame, FramePaths, ModelRef, decode_coord,
    encode_camera_depth, encode_coord, read_bbox_extents, read_color, read_depth, read_detections,
    read_label, read_mask, read_meta, read_obj, read_real_extents,
};
use dualpose_data::png_io::{write_png_u8, write_png_u16};
use dualpose_data::{DataError, write_atomically};
use dualpose_pickle::{NdArray, Value, to_bytes};

struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("dualpose-data-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    fn file(&self, name: &str, text: &str) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn message(e: DataError) -> String {
    e.to_string()
}

#[test]
fn meta_files_of_both_datasets_and_their_errors() {
    let dir = TempDir::new("meta");
    let real = read_meta(&dir.file(
        "r_meta.txt",
        "1 1 bottle_red_stanford_norm\n\n2 6 mug_brown_starbucks_norm\n",
    ))
    .unwrap();
    assert_eq!(real.len(), 2);
    assert_eq!(real[1].class_id, 6);
    assert_eq!(
        real[0].model,
        ModelRef::Real {
            name: "bottle_red_stanford_norm".into()
        }
    );
    let camera = read_meta(&dir.file(
        "c_meta.txt",
        "3 5 03642806 fdec2b8af5dd988cef56c22fd326c67\n4 0 02954340 abc\n",
    ))
    .unwrap();
    assert_eq!(camera[0].model.name(), "fdec2b8af5dd988cef56c22fd326c67");
    assert_eq!(camera[1].class_id, 0);
    for (text, expected) in [
        ("1 1\n", "line 1: 2 columns"),
        ("1 9 x\n", "class id `9`"),
        ("x 1 name\n", "instance id `x`"),
        ("1 1 a\n1 2 b\n", "line 2: instance id 1 appears twice"),
        ("1 1 a b c\n", "5 columns"),
    ] {
        let path = dir.file("bad_meta.txt", text);
        let err = message(read_meta(&path).unwrap_err());
        assert!(
            err.contains(expected) && err.contains("bad_meta.txt"),
            "{err}"
        );
    }
    match read_meta(&dir.0.join("absent_meta.txt")) {
        Err(DataError::Missing { path }) => assert!(path.ends_with("absent_meta.txt")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn depth_encodings_masks_colours_and_coordinates() {
    let dir = TempDir::new("maps");
    // CAMERA: 3-channel 256 G + R, with the sentinel.
    let values = [0u16, 1, 255, 256, 1234, CAMERA_DEPTH_SENTINEL];
    let encoded: Vec<u8> = values
        .iter()
        .flat_map(|&d| encode_camera_depth(d))
        .collect();
    assert_eq!(
        &encoded[12..15],
        &[1234 % 256, 1234 / 256, 0].map(|v| v as u8)
    );
    let camera = dir.0.join("c_depth.png");
    write_png_u8(&camera, 3, 2, 3, &encoded).unwrap();
    assert_eq!(read_depth(&camera, false).unwrap().millimetres, values);
    assert_eq!(read_depth(&camera, true).unwrap().millimetres[5], 0);
    // REAL: 16-bit as is.
    let real = dir.0.join("r_depth.png");
    write_png_u16(&real, 3, 2, &values).unwrap();
    assert_eq!(read_depth(&real, false).unwrap().millimetres, values);
    // Grey-alpha depth is neither encoding.
    let odd = dir.0.join("odd.png");
    write_png_u8(&odd, 1, 1, 2, &[1, 2]).unwrap();
    assert!(message(read_depth(&odd, true).unwrap_err()).contains("2 channels"));
    // Another unit: YCB-Video's 0.1 mm (BOP depth_scale 0.1) rounds to the millimetre, and a
    // value past 65,535 mm in a coarser unit becomes no depth.
    let tenths = DepthMap::from_units(3, 1, &[15, 12345, 65535], 0.1);
    assert_eq!(tenths.millimetres, vec![2, 1235, 6554]);
    // A float map (metres, from the Python package): rounded; negative, NaN and far are no depth.
    let metres = DepthMap::from_units(5, 1, &[0.7504, -0.2, f64::NAN, 70.0, 0.0], 1000.0);
    assert_eq!(metres.millimetres, vec![750, 0, 0, 0, 0]);
    let centimetres = read_depth(&real, false).unwrap().rescaled(10.0);
    assert_eq!(centimetres.millimetres, vec![0, 10, 2550, 2560, 12340, 0]);
    assert_eq!(
        read_depth(&real, false).unwrap().rescaled(1.0).millimetres,
        values
    );

    // RGBA colour loses alpha; a grey colour image is refused.
    let rgba = dir.0.join("rgba.png");
    write_png_u8(&rgba, 1, 2, 4, &[1, 2, 3, 255, 4, 5, 6, 0]).unwrap();
    assert_eq!(read_color(&rgba).unwrap().data, vec![1, 2, 3, 4, 5, 6]);
    let grey = dir.0.join("grey.png");
    write_png_u8(&grey, 1, 1, 1, &[7]).unwrap();
    assert!(message(read_color(&grey).unwrap_err()).contains("3 or 4 channels"));
    // A 16-bit mask is refused; an RGB mask reads its R channel.
    assert!(message(read_mask(&real).unwrap_err()).contains("8-bit"));
    let rgb_mask = dir.0.join("m.png");
    write_png_u8(&rgb_mask, 2, 1, 3, &[3, 9, 9, 255, 0, 0]).unwrap();
    assert_eq!(read_mask(&rgb_mask).unwrap().ids, vec![3, 255]);
    // Coordinates: z is stored flipped.
    assert_eq!(encode_coord([0.0, 1.0, 0.0]), [0, 255, 255]);
    assert_eq!(decode_coord([255, 0, 255]), [1.0, 0.0, 0.0]);
    let c = decode_coord(encode_coord([0.2, 0.5, 0.9]));
    assert!((c[2] - 0.9).abs() < 0.5 / 255.0 + 1e-6);
    // Not a PNG at all.
    let junk = dir.file("junk.png", "hello");
    assert!(message(read_color(&junk).unwrap_err()).contains("junk.png: not a readable PNG"));
}

fn write_frame(prefix: &Path, coord_width: u32) {
    let with = |s: &str| PathBuf::from(format!("{}{s}", prefix.display()));
    write_png_u8(&with("_color.png"), 2, 2, 3, &[0; 12]).unwrap();
    write_png_u16(&with("_depth.png"), 2, 2, &[500, 0, 500, 500]).unwrap();
    write_png_u8(&with("_mask.png"), 2, 2, 1, &[1, 1, 255, 1]).unwrap();
    write_png_u8(
        &with("_coord.png"),
        coord_width,
        2,
        3,
        &vec![128; coord_width as usize * 6],
    )
    .unwrap();
    std::fs::write(with("_meta.txt"), "1 4 can_norm\n").unwrap();
}

#[test]
fn frames_must_have_one_size_and_all_files() {
    let dir = TempDir::new("frame");
    let good = dir.0.join("0000");
    write_frame(&good, 2);
    let paths = FramePaths::new(&good);
    assert!(paths.complete());
    let composed = paths
        .clone()
        .with_composed_depth(Path::new("/d"), "train/00001/0002");
    assert_eq!(
        composed.depth,
        Path::new("/d/camera_full_depths/train/00001/0002_composed.png")
    );
    assert!(!composed.complete());
    let frame = Frame::read(&paths).unwrap();
    assert_eq!((frame.width(), frame.height()), (2, 2));
    let pixels = dualpose_data::instance::instance_pixels(
        &frame,
        1,
        &dualpose_geometry::datasets::nocs::REAL,
    );
    // Pixel (0, 1) has no depth and (1, 0) is background.
    assert_eq!(pixels.pixels, vec![(0, 0), (1, 1)]);
    assert!((pixels.points[0].z - 0.5).abs() < 1e-12);

    let bad = dir.0.join("0001");
    write_frame(&bad, 3);
    let err = message(Frame::read(&FramePaths::new(&bad)).unwrap_err());
    assert!(
        err.contains("0001_coord.png") && err.contains("3x2 differs"),
        "{err}"
    );
    std::fs::remove_file(FramePaths::new(&bad).meta).unwrap();
    assert!(!FramePaths::new(&bad).complete());
}

#[test]
fn model_files() {
    let dir = TempDir::new("models");
    let e = read_bbox_extents(&dir.file("bbox.txt", "0.3 0.4 0.2\n-0.3 -0.4 -0.2\n")).unwrap();
    assert!((e - dualpose_geometry::nalgebra::Vector3::new(0.6, 0.8, 0.4)).norm() < 1e-12);
    assert!(
        message(read_bbox_extents(&dir.file("b2.txt", "-1 -1 -1\n1 1 1\n")).unwrap_err())
            .contains("maximum")
    );
    assert!(
        message(read_bbox_extents(&dir.file("b3.txt", "1 2 3\n")).unwrap_err())
            .contains("3 numbers")
    );
    let r = read_real_extents(&dir.file("x_norm.txt", "3 0 4\n"));
    assert!(r.is_err());
    let r = read_real_extents(&dir.file("y_norm.txt", "3 4 12\n")).unwrap();
    assert!((r.norm() - 1.0).abs() < 1e-12);
    assert!(
        message(read_real_extents(&dir.file("z_norm.txt", "1 nan 2")).unwrap_err())
            .contains("`nan`")
    );

    let obj = dir.file(
        "m.obj",
        "# comment\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1 4/4/1\nf -1 -2 -3\n",
    );
    let mesh = read_obj(&obj, true).unwrap();
    assert_eq!(mesh.vertices[0], [0.0, 0.0, -1.0]);
    assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3], [3, 2, 1]]);
    let bad = dir.file("bad.obj", "v 0 0 0\nf 1 2 3\n");
    assert!(message(read_obj(&bad, false).unwrap_err()).contains("line 2: face index 2"));
}

fn label_dict(drop: Option<&str>) -> Value {
    let mut items = vec![
        ("class_ids", Value::List(vec![Value::Int(1)])),
        ("instance_ids", Value::List(vec![Value::Int(3)])),
        ("model_list", Value::List(vec![Value::Str("abc".into())])),
        (
            "bboxes",
            Value::Array(NdArray::from_i32(vec![1, 4], &[1, 2, 30, 40])),
        ),
        ("scales", Value::Array(NdArray::from_f32(vec![1], &[0.25]))),
        (
            "rotations",
            Value::Array(NdArray::from_f32(
                vec![1, 3, 3],
                &[1., 0., 0., 0., 1., 0., 0., 0., 1.],
            )),
        ),
        (
            "translations",
            Value::Array(NdArray::from_f32(vec![1, 3], &[0.1, 0.2, 0.9])),
        ),
    ];
    if let Some(key) = drop {
        items.retain(|(k, _)| *k != key);
    }
    Value::dict(items)
}

#[test]
fn labels_and_detections() {
    let dir = TempDir::new("pickles");
    let path = dir.0.join("0000_label.pkl");
    write_atomically(&path, &to_bytes(&label_dict(None), 3).unwrap()).unwrap();
    let labels = read_label(&path).unwrap();
    assert_eq!(labels[0].instance_id, 3);
    assert_eq!(labels[0].bbox, [1, 2, 30, 40]);
    assert!(labels[0].pose.is_none() && labels[0].size.is_none());
    assert!((labels[0].translation.z - 0.9).abs() < 1e-6);
    write_atomically(&path, &to_bytes(&label_dict(Some("rotations")), 2).unwrap()).unwrap();
    let err = message(read_label(&path).unwrap_err());
    assert!(
        err.contains("0000_label.pkl") && err.contains("missing key `rotations`"),
        "{err}"
    );
    std::fs::write(&path, b"\x80\x03}q\x00(").unwrap();
    assert!(message(read_label(&path).unwrap_err()).contains("not a readable pickle"));

    // SPD's Mask R-CNN key set, masks (H, W, M).
    let masks: Vec<bool> = (0..2 * 3 * 2).map(|i| i % 2 == 0).collect();
    let spd = Value::dict([
        (
            "class_ids",
            Value::Array(NdArray::from_i32(vec![2], &[6, 1])),
        ),
        (
            "scores",
            Value::Array(NdArray::from_f32(vec![2], &[0.9, 0.5])),
        ),
        (
            "rois",
            Value::Array(NdArray::from_i32(vec![2, 4], &[0, 0, 2, 3, 0, 0, 1, 1])),
        ),
        (
            "masks",
            Value::Array(NdArray::from_bool(vec![2, 3, 2], &masks)),
        ),
    ]);
    let file = dir.0.join("results_test_scene_1_0000.pkl");
    write_atomically(&file, &to_bytes(&spd, 3).unwrap()).unwrap();
    let d = read_detections(&file).unwrap();
    assert_eq!((d.height, d.width), (2, 3));
    assert_eq!(d.detections[0].mask, vec![true; 6]);
    assert_eq!(d.detections[1].mask, vec![false; 6]);
    assert_eq!(d.detections[0].class_id, 6);
    let wrong = Value::dict([
        (
            "class_ids",
            Value::Array(NdArray::from_i32(vec![2], &[6, 1])),
        ),
        (
            "scores",
            Value::Array(NdArray::from_f32(vec![2], &[0.9, 0.5])),
        ),
        ("rois", Value::Array(NdArray::from_i32(vec![2, 4], &[0; 8]))),
        (
            "masks",
            Value::Array(NdArray::from_bool(vec![2, 3, 3], &[false; 18])),
        ),
    ]);
    write_atomically(&file, &to_bytes(&wrong, 3).unwrap()).unwrap();
    assert!(message(read_detections(&file).unwrap_err()).contains("3 masks for 2 detections"));
}
