//! YCB-Video: frames (`-color.png`, `-depth.png`, `-label.png`, `-meta.mat`), the class list,
//! model points and the keyframe list; and the writers of the meta and model files that the
//! synthetic YCB-style datasets use.

use std::path::{Path, PathBuf};

use dualpose_geometry::camera::Intrinsics;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};

use crate::mat::read_mat;
use crate::nocs::{DepthMap, RgbImage, read_color};
use crate::png_io::{Samples, read_png};
use crate::{DataError, read_text};

use dualpose_geometry::datasets::ycb::camera_of_video;

/// The intrinsics of the frame `entry` (a list entry such as `data/0048/000001`): the meta's
/// `intrinsic_matrix` when present, else the camera of the video the entry names. An entry that
/// names no video (`data_syn/000001`) without intrinsics in its meta is an error naming `prefix`.
pub fn frame_intrinsics(
    meta: &YcbMeta,
    entry: &str,
    prefix: &Path,
) -> Result<Intrinsics, DataError> {
    if let Some(k) = meta.intrinsics {
        return Ok(k);
    }
    let video = entry
        .trim_start_matches("data/")
        .split('/')
        .next()
        .and_then(|v| v.parse::<u32>().ok());
    video.map(camera_of_video).ok_or_else(|| {
        DataError::format(
            prefix,
            format!(
                "the meta has no intrinsic_matrix and `{entry}` names no video (NNNN/) to take the camera from"
            ),
        )
    })
}

/// One object of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct YcbObject {
    /// 1-based class index into `classes.txt` (the label value).
    pub class_index: u8,
    /// Rotation, object to camera.
    pub rotation: Matrix3<f64>,
    /// Translation, metres.
    pub translation: Vector3<f64>,
}

/// A frame's `-meta.mat`.
#[derive(Debug, Clone, PartialEq)]
pub struct YcbMeta {
    /// Objects in `cls_indexes` order.
    pub objects: Vec<YcbObject>,
    /// Depth PNG units per metre (10000).
    pub factor_depth: f64,
    /// `intrinsic_matrix` when present.
    pub intrinsics: Option<Intrinsics>,
}

/// Reads `-meta.mat`: `cls_indexes` (N x 1), `poses` (3 x 4 x N, column-major), `factor_depth`,
/// and `intrinsic_matrix`.
pub fn read_meta(path: &Path) -> Result<YcbMeta, DataError> {
    let vars = read_mat(path)?;
    let get = |name: &str| {
        vars.get(name)
            .ok_or_else(|| DataError::format(path, format!("missing variable `{name}`")))
    };
    let classes = get("cls_indexes")?;
    let poses = get("poses")?;
    let n = classes.data.len();
    let pose_count = if poses.dims.len() >= 3 {
        poses.dims[2]
    } else {
        1
    };
    if poses.dims.first() != Some(&3) || poses.dims.get(1) != Some(&4) || pose_count != n {
        return Err(DataError::format(
            path,
            format!(
                "`poses` has dimensions {:?} for {n} objects, expected 3 x 4 x {n}",
                poses.dims
            ),
        ));
    }
    let mut objects = Vec::with_capacity(n);
    for (k, &c) in classes.data.iter().enumerate() {
        if !(1.0..=255.0).contains(&c) || c.fract() != 0.0 {
            return Err(DataError::format(
                path,
                format!("class index {c} of object {k} (label images hold the classes 1 to 255)"),
            ));
        }
        let at = |r: usize, col: usize| poses.at(&[r, col, k]).unwrap_or(f64::NAN);
        let rotation = Matrix3::from_fn(&at);
        let translation = Vector3::new(at(0, 3), at(1, 3), at(2, 3));
        if !rotation
            .iter()
            .chain(translation.iter())
            .all(|v| v.is_finite())
        {
            return Err(DataError::format(
                path,
                format!("non-finite pose of object {k}"),
            ));
        }
        objects.push(YcbObject {
            class_index: c as u8,
            rotation,
            translation,
        });
    }
    let factor_depth = get("factor_depth")?.data.first().copied().unwrap_or(0.0);
    if !(factor_depth > 0.0 && factor_depth.is_finite()) {
        return Err(DataError::format(
            path,
            format!("factor_depth {factor_depth}"),
        ));
    }
    let intrinsics = vars.get("intrinsic_matrix").and_then(|k| {
        (k.dims == [3, 3]).then(|| Intrinsics {
            fx: k.at(&[0, 0]).unwrap_or(0.0),
            fy: k.at(&[1, 1]).unwrap_or(0.0),
            cx: k.at(&[0, 2]).unwrap_or(0.0),
            cy: k.at(&[1, 2]).unwrap_or(0.0),
        })
    });
    Ok(YcbMeta {
        objects,
        factor_depth,
        intrinsics,
    })
}

/// The files of one frame from its prefix (`data/0048/000001`).
pub fn frame_paths(prefix: &Path) -> [PathBuf; 4] {
    ["-color.png", "-depth.png", "-label.png", "-meta.mat"].map(|s| crate::with_suffix(prefix, s))
}

/// One YCB-Video frame.
#[derive(Debug, Clone, PartialEq)]
pub struct YcbFrame {
    /// Colour.
    pub color: RgbImage,
    /// Depth converted to millimetres (`value * 1000 / factor_depth`, rounded; [`DepthMap::from_units`]).
    pub depth: DepthMap,
    /// Per-pixel class index (0 background).
    pub label: Vec<u8>,
    /// Metadata.
    pub meta: YcbMeta,
}

/// Reads a frame and checks that its maps agree in size.
pub fn read_frame(prefix: &Path) -> Result<YcbFrame, DataError> {
    let [color_path, depth_path, label_path, meta_path] = frame_paths(prefix);
    let color = read_color(&color_path)?;
    let meta = read_meta(&meta_path)?;
    let depth_png = read_png(&depth_path)?;
    let raw: Vec<u16> = match (&depth_png.samples, depth_png.channels) {
        (Samples::U16(d), 1) => d.clone(),
        _ => {
            return Err(DataError::format(
                &depth_path,
                "YCB depth must be 16-bit single-channel",
            ));
        }
    };
    let depth = DepthMap::from_units(
        depth_png.width,
        depth_png.height,
        &raw,
        1000.0 / meta.factor_depth,
    );
    let label_png = read_png(&label_path)?;
    let label = match (&label_png.samples, label_png.channels) {
        (Samples::U8(d), 1) => d.clone(),
        (Samples::U8(d), c @ 3..=4) => d.chunks_exact(c).map(|p| p[0]).collect(),
        _ => {
            return Err(DataError::format(
                &label_path,
                "a label image must be 8-bit",
            ));
        }
    };
    for (path, size) in [
        (&depth_path, (depth.width, depth.height)),
        (&label_path, (label_png.width, label_png.height)),
    ] {
        if size != (color.width, color.height) {
            return Err(DataError::format(
                path,
                "size differs from the colour image",
            ));
        }
    }
    Ok(YcbFrame {
        color,
        depth,
        label,
        meta,
    })
}

/// PoseCNN's segmentation of one keyframe (`YCB_Video_toolbox/results_PoseCNN_RSS2018/NNNNNN.mat`,
/// the detections DenseFusion and DualPoseNet evaluate with).
#[derive(Debug, Clone, PartialEq)]
pub struct PosecnnSegmentation {
    /// Per-pixel class index, row-major `[height, width]` (0 background).
    pub label: Vec<u8>,
    /// Classes PoseCNN detected, in `rois` order (column 2 of each row).
    pub classes: Vec<u32>,
    /// Their boxes `[x1, y1, x2, y2]` (pixels, columns 3 to 6 of each row).
    pub boxes: Vec<[f64; 4]>,
}

impl PosecnnSegmentation {
    /// The box of the first detection of `class` (the one the YCB-Video toolbox scores).
    pub fn roi_of(&self, class: u32) -> Option<[f64; 4]> {
        let k = self.classes.iter().position(|&c| c == class)?;
        self.boxes.get(k).copied()
    }
}

/// PoseCNN's results file of keyframe `k` (by position in the keyframe list):
/// `<root>/<folder>/NNNNNN.mat`.
pub fn posecnn_path(root: &Path, folder: &Path, k: usize) -> PathBuf {
    root.join(folder).join(format!("{k:06}.mat"))
}

/// Reads a PoseCNN results file: `labels` (`height x width` class indices) and `rois` (one row
/// per detection, `[batch, class, x1, y1, x2, y2, ...]`); the labels must match the frame size.
pub fn read_posecnn(
    path: &Path,
    width: usize,
    height: usize,
) -> Result<PosecnnSegmentation, DataError> {
    let vars = read_mat(path)?;
    let get = |name: &str| {
        vars.get(name)
            .ok_or_else(|| DataError::format(path, format!("missing variable `{name}`")))
    };
    let labels = get("labels")?;
    if labels.dims.get(..2) != Some(&[height, width][..])
        || labels.dims.iter().skip(2).any(|&d| d != 1)
    {
        return Err(DataError::format(
            path,
            format!(
                "`labels` has dimensions {:?}; the frame is {height} x {width}",
                labels.dims
            ),
        ));
    }
    let mut label = Vec::with_capacity(width * height);
    for row in 0..height {
        for col in 0..width {
            let v = labels.at(&[row, col]).unwrap_or(f64::NAN);
            if !(0.0..=255.0).contains(&v) || v.fract() != 0.0 {
                return Err(DataError::format(
                    path,
                    format!("`labels` value {v} at row {row}, column {col} is not a class index"),
                ));
            }
            label.push(v as u8);
        }
    }
    let rois = get("rois")?;
    let rows = rois.dims.first().copied().unwrap_or(0);
    let mut classes = Vec::new();
    let mut boxes = Vec::new();
    if rows > 0 && !rois.data.is_empty() {
        if rois.dims.len() != 2 || rois.dims[1] < 6 {
            return Err(DataError::format(
                path,
                format!(
                    "`rois` has dimensions {:?}, expected N x 6 (batch, class, x1, y1, x2, y2)",
                    rois.dims
                ),
            ));
        }
        for r in 0..rows {
            let c = rois.at(&[r, 1]).unwrap_or(f64::NAN);
            if !((1.0..=255.0).contains(&c) && c.fract() == 0.0) {
                return Err(DataError::format(
                    path,
                    format!("`rois` row {r}: class {c} is not a class index"),
                ));
            }
            let b = [2, 3, 4, 5].map(|k| rois.at(&[r, k]).unwrap_or(f64::NAN));
            if b.iter().any(|v| !v.is_finite()) {
                return Err(DataError::format(
                    path,
                    format!("`rois` row {r}: box {b:?} is not finite"),
                ));
            }
            classes.push(c as u32);
            boxes.push(b);
        }
    }
    Ok(PosecnnSegmentation {
        label,
        classes,
        boxes,
    })
}

/// `classes.txt`: one class name per line (index + 1 is the label value).
pub fn read_classes(path: &Path) -> Result<Vec<String>, DataError> {
    let names: Vec<String> = read_text(path)?
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect();
    if names.is_empty() {
        return Err(DataError::format(path, "no class names"));
    }
    Ok(names)
}

/// The model points of class `name`: `<root>/<models>/<name>/points.xyz`.
pub fn model_points_path(root: &Path, models: &Path, name: &str) -> PathBuf {
    root.join(models).join(name).join("points.xyz")
}

/// `points.xyz`: three numbers per line, metres.
pub fn read_points_xyz(path: &Path) -> Result<Vec<Vector3<f64>>, DataError> {
    let text = read_text(path)?;
    let mut points = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|t| t.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| DataError::format(path, format!("line {}: not numbers", i + 1)))?;
        match v.len() {
            0 => {}
            n if n >= 3 => points.push(Vector3::new(v[0], v[1], v[2])),
            n => {
                return Err(DataError::format(
                    path,
                    format!("line {}: {n} numbers", i + 1),
                ));
            }
        }
    }
    Ok(points)
}

/// The frame prefix of a list entry (`0048/000001` as `image_sets/*.txt` write it, or
/// `data/0048/000001` as DenseFusion's lists): `root/entry` when its colour image exists, else
/// `root/data/entry`.
pub fn find_frame(root: &Path, entry: &str) -> PathBuf {
    let direct = root.join(entry);
    if frame_paths(&direct)[0].is_file() {
        return direct;
    }
    let under_data = root.join("data").join(entry);
    if frame_paths(&under_data)[0].is_file() {
        under_data
    } else {
        direct
    }
}

/// Writes `-meta.mat` as YCB-Video stores it: `cls_indexes` (N x 1), `poses` (3 x 4 x N),
/// `factor_depth` (1 x 1) and, when known, `intrinsic_matrix` (3 x 3).
pub fn write_meta(path: &Path, meta: &YcbMeta) -> Result<(), DataError> {
    use crate::mat::{MatArray, write_mat};
    let n = meta.objects.len();
    let classes = MatArray {
        dims: vec![n, 1],
        data: meta
            .objects
            .iter()
            .map(|o| f64::from(o.class_index))
            .collect(),
    };
    let mut poses = vec![0.0; 12 * n];
    for (k, o) in meta.objects.iter().enumerate() {
        for r in 0..3 {
            for c in 0..3 {
                poses[r + 3 * c + 12 * k] = o.rotation[(r, c)];
            }
            poses[r + 9 + 12 * k] = o.translation[r];
        }
    }
    let poses = MatArray {
        dims: vec![3, 4, n],
        data: poses,
    };
    let factor = MatArray {
        dims: vec![1, 1],
        data: vec![meta.factor_depth],
    };
    let mut variables = vec![
        ("cls_indexes", &classes),
        ("poses", &poses),
        ("factor_depth", &factor),
    ];
    let k = meta.intrinsics.map(|k| MatArray {
        dims: vec![3, 3],
        data: vec![k.fx, 0.0, 0.0, 0.0, k.fy, 0.0, k.cx, k.cy, 1.0],
    });
    if let Some(k) = &k {
        variables.push(("intrinsic_matrix", k));
    }
    write_mat(path, &variables)
}

/// `points.xyz` text: one `x y z` line per point, metres, six decimals (as the dataset's).
pub fn format_points_xyz(points: &[Vector3<f64>]) -> String {
    points
        .iter()
        .map(|p| format!("{:.6} {:.6} {:.6}\n", p.x, p.y, p.z))
        .collect()
}
