//! NOCS CAMERA / REAL per-frame files, object model files, SPD labels and detection pickles
//! (formats in the project's dataset notes; the encodings here are the exact inverse of the
//! writers in `dualpose-synth`). The model files are read by `models`, re-exported here.

use std::path::{Path, PathBuf};

use dualpose_geometry::nalgebra::{Matrix3, Matrix4, Vector3};
use dualpose_pickle::Value;
use dualpose_pickle::fields::{integers, matrices, numbers, required, rows, strings};

use crate::png_io::{PngImage, Samples, read_png};
use crate::{DataError, read_file, read_text};

/// Mask value of background pixels.
pub const BACKGROUND_ID: u8 = 255;
/// CAMERA depth value meaning "no depth".
pub const CAMERA_DEPTH_SENTINEL: u16 = 32001;

mod models;
pub mod pickles;

pub use models::*;

/// Which NOCS dataset a frame belongs to (sets the depth encoding, the meta columns and the
/// intrinsics).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Synthetic CAMERA frames: 3-channel encoded depth, 4-column meta.
    Camera,
    /// REAL275 frames: 16-bit depth, 3-column meta.
    Real,
}

impl std::str::FromStr for Style {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "camera" => Ok(Self::Camera),
            "real" => Ok(Self::Real),
            other => Err(format!("unknown style `{other}` (expected camera or real)")),
        }
    }
}

impl std::fmt::Display for Style {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Camera => "camera",
            Self::Real => "real",
        })
    }
}

impl Style {
    /// The dataset's intrinsics.
    pub fn intrinsics(self) -> dualpose_geometry::camera::Intrinsics {
        match self {
            Self::Camera => dualpose_geometry::datasets::nocs::CAMERA,
            Self::Real => dualpose_geometry::datasets::nocs::REAL,
        }
    }
}

/// An 8-bit RGB image.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `height * width * 3` samples.
    pub data: Vec<u8>,
}

/// A depth map in millimetres (0 = no depth).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `height * width` values.
    pub millimetres: Vec<u16>,
}

impl DepthMap {
    /// A depth map from raw sensor values in units of `mm_per_unit` millimetres (BOP's
    /// `depth_scale`: 1 for NOCS and LineMOD, 0.1 for YCB-Video's PNGs, whose `factor_depth` is
    /// 10,000 per metre), rounded to the millimetre. A value beyond 65,535 mm becomes 0 (no
    /// depth), and so do negative and NaN values of a float map. `mm_per_unit` must be finite
    /// and positive (the caller checks user input).
    pub fn from_units<T: Copy + Into<f64>>(
        width: u32,
        height: u32,
        raw: &[T],
        mm_per_unit: f64,
    ) -> Self {
        let millimetres = raw
            .iter()
            .map(|&d| {
                let mm = (d.into() * mm_per_unit).round();
                if mm <= f64::from(u16::MAX) {
                    mm as u16
                } else {
                    0
                }
            })
            .collect();
        Self {
            width,
            height,
            millimetres,
        }
    }

    /// This map read as values in units of `mm_per_unit` millimetres, converted to millimetres
    /// ([`DepthMap::from_units`]); the identity for 1.
    pub fn rescaled(self, mm_per_unit: f64) -> Self {
        if mm_per_unit == 1.0 {
            return self;
        }
        Self::from_units(self.width, self.height, &self.millimetres, mm_per_unit)
    }
}

/// A per-pixel instance id map (255 = background).
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceMask {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `height * width` ids.
    pub ids: Vec<u8>,
}

/// A decoded NOCS coordinate map, values in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct CoordMap {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `height * width` NOCS coordinates.
    pub data: Vec<[f32; 3]>,
}

fn check_eight_bit<'a>(
    path: &Path,
    image: &'a PngImage,
    what: &str,
) -> Result<&'a [u8], DataError> {
    match &image.samples {
        Samples::U8(d) => Ok(d),
        Samples::U16(_) => Err(DataError::format(
            path,
            format!("a {what} must be an 8-bit PNG, found 16-bit samples"),
        )),
    }
}

/// Reads `*_color.png`: RGB, or RGBA with the alpha dropped.
pub fn read_color(path: &Path) -> Result<RgbImage, DataError> {
    let image = read_png(path)?;
    let data = check_eight_bit(path, &image, "colour image")?;
    let data = match image.channels {
        3 => data.to_vec(),
        4 => data
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        c => {
            return Err(DataError::format(
                path,
                format!("a colour image needs 3 or 4 channels, found {c}"),
            ));
        }
    };
    Ok(RgbImage {
        width: image.width,
        height: image.height,
        data,
    })
}

/// The CAMERA 3-channel encoding of a depth in millimetres: `R = d mod 256`, `G = d / 256`, `B = 0`.
pub fn encode_camera_depth(millimetres: u16) -> [u8; 3] {
    [(millimetres & 0xff) as u8, (millimetres >> 8) as u8, 0]
}

/// Reads a depth PNG by its shape: a 16-bit single channel is millimetres as is (REAL); a
/// 3- or 4-channel 8-bit image is the CAMERA encoding `256 G + R`. With `sentinel_to_zero`, the
/// CAMERA "no depth" value 32001 becomes 0 (the DualPoseNet / SPD convention).
pub fn read_depth(path: &Path, sentinel_to_zero: bool) -> Result<DepthMap, DataError> {
    let image = read_png(path)?;
    let millimetres: Vec<u16> = match (&image.samples, image.channels) {
        (Samples::U16(d), 1) => d.clone(),
        (Samples::U8(d), c @ (3 | 4)) => d
            .chunks_exact(c)
            .map(|p| u16::from(p[1]) * 256 + u16::from(p[0]))
            .collect(),
        (Samples::U8(d), 1) => d.iter().map(|&v| u16::from(v)).collect(),
        (s, c) => {
            let bits = if matches!(s, Samples::U16(_)) { 16 } else { 8 };
            return Err(DataError::format(
                path,
                format!(
                    "a depth image is 16-bit grey or 8-bit 3-channel encoded, found {bits}-bit with {c} channels"
                ),
            ));
        }
    };
    let millimetres = if sentinel_to_zero {
        millimetres
            .into_iter()
            .map(|d| if d == CAMERA_DEPTH_SENTINEL { 0 } else { d })
            .collect()
    } else {
        millimetres
    };
    Ok(DepthMap {
        width: image.width,
        height: image.height,
        millimetres,
    })
}

/// Reads `*_mask.png`: grey, or the R channel of an RGB(A) image (channel 2 of OpenCV's BGR).
pub fn read_mask(path: &Path) -> Result<InstanceMask, DataError> {
    let image = read_png(path)?;
    let data = check_eight_bit(path, &image, "mask")?;
    let ids = match image.channels {
        1 => data.to_vec(),
        c @ (2..=4) => data.chunks_exact(c).map(|p| p[0]).collect(),
        c => return Err(DataError::format(path, format!("a mask with {c} channels"))),
    };
    Ok(InstanceMask {
        width: image.width,
        height: image.height,
        ids,
    })
}

/// The coordinate-map encoding of a NOCS coordinate in [0, 1]: `(x, y, 1 - z)` scaled to 0..255
/// and rounded.
pub fn encode_coord(nocs: [f64; 3]) -> [u8; 3] {
    let q = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [q(nocs[0]), q(nocs[1]), q(1.0 - nocs[2])]
}

/// Decodes one coordinate-map pixel: `x = R/255, y = G/255, z = 1 - B/255`.
pub fn decode_coord(rgb: [u8; 3]) -> [f32; 3] {
    [
        f32::from(rgb[0]) / 255.0,
        f32::from(rgb[1]) / 255.0,
        1.0 - f32::from(rgb[2]) / 255.0,
    ]
}

/// Reads `*_coord.png` (RGB or RGBA, 8-bit).
pub fn read_coord(path: &Path) -> Result<CoordMap, DataError> {
    let image = read_png(path)?;
    let data = check_eight_bit(path, &image, "coordinate map")?;
    let c = image.channels;
    if c != 3 && c != 4 {
        return Err(DataError::format(
            path,
            format!("a coordinate map needs 3 or 4 channels, found {c}"),
        ));
    }
    Ok(CoordMap {
        width: image.width,
        height: image.height,
        data: data
            .chunks_exact(c)
            .map(|p| decode_coord([p[0], p[1], p[2]]))
            .collect(),
    })
}

/// The model of one meta line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelRef {
    /// CAMERA: ShapeNet synset and model id (`obj_models/<split>/<synset>/<id>/`).
    Camera {
        /// ShapeNet synset id.
        synset: String,
        /// Model id.
        model_id: String,
    },
    /// REAL: model name (`obj_models/real_<split>/<name>.txt`).
    Real {
        /// Model name with the `_norm` suffix.
        name: String,
    },
}

impl ModelRef {
    /// The name used in `model_list` of the SPD labels (the model id or the REAL name).
    pub fn name(&self) -> &str {
        match self {
            Self::Camera { model_id, .. } => model_id,
            Self::Real { name } => name,
        }
    }
}

/// One line of `*_meta.txt`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetaEntry {
    /// Instance id (the mask value).
    pub instance_id: u8,
    /// NOCS class id, 0 for distractors.
    pub class_id: u8,
    /// The model.
    pub model: ModelRef,
}

impl MetaEntry {
    /// Whether the official preparation trains on this instance in a `style` frame: not a
    /// distractor (class 0) and not one of the catalogue's improper models
    /// ([`dualpose_geometry::datasets::Dataset::improper_models`]).
    pub fn is_trained_on(&self, style: Style) -> bool {
        let improper = dualpose_geometry::datasets::Dataset::Nocs
            .is_improper(&style.to_string(), self.model.name());
        self.class_id != 0 && !improper
    }
}

/// Parses `*_meta.txt`: 3 columns (REAL) or 4 columns (CAMERA) per line; blank lines ignored.
pub fn read_meta(path: &Path) -> Result<Vec<MetaEntry>, DataError> {
    let text = read_text(path)?;
    let mut entries = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        let at =
            |message: String| DataError::format(path, format!("line {}: {message}", index + 1));
        let number = |text: &str, what: &str, max: u8| -> Result<u8, DataError> {
            text.parse::<u8>()
                .ok()
                .filter(|v| *v <= max)
                .ok_or_else(|| at(format!("{what} `{text}` is not an integer in 0..={max}")))
        };
        let instance_id = number(fields[0], "instance id", 254)?;
        let class_id = number(fields.get(1).copied().unwrap_or(""), "class id", 6)?;
        let model = match fields.len() {
            3 => ModelRef::Real {
                name: fields[2].to_string(),
            },
            4 => ModelRef::Camera {
                synset: fields[2].to_string(),
                model_id: fields[3].to_string(),
            },
            n => return Err(at(format!("{n} columns, expected 3 (REAL) or 4 (CAMERA)"))),
        };
        if entries
            .iter()
            .any(|e: &MetaEntry| e.instance_id == instance_id)
        {
            return Err(at(format!("instance id {instance_id} appears twice")));
        }
        entries.push(MetaEntry {
            instance_id,
            class_id,
            model,
        });
    }
    Ok(entries)
}

/// Formats meta lines in the style's column layout.
pub fn format_meta(entries: &[MetaEntry]) -> String {
    let mut out = String::new();
    for e in entries {
        match &e.model {
            ModelRef::Camera { synset, model_id } => out.push_str(&format!(
                "{} {} {synset} {model_id}\n",
                e.instance_id, e.class_id
            )),
            ModelRef::Real { name } => {
                out.push_str(&format!("{} {} {name}\n", e.instance_id, e.class_id))
            }
        }
    }
    out
}

/// The files of one NOCS frame, from its prefix (`.../0000` for `0000_color.png` etc.).
#[derive(Debug, Clone, PartialEq)]
pub struct FramePaths {
    /// `<prefix>_color.png`.
    pub color: PathBuf,
    /// `<prefix>_depth.png`.
    pub depth: PathBuf,
    /// `<prefix>_mask.png`.
    pub mask: PathBuf,
    /// `<prefix>_coord.png`.
    pub coord: PathBuf,
    /// `<prefix>_meta.txt`.
    pub meta: PathBuf,
    /// `<prefix>_label.pkl` (SPD labels; optional).
    pub label: PathBuf,
}

impl FramePaths {
    /// The paths of the frame with this prefix.
    pub fn new(prefix: &Path) -> Self {
        let with = |suffix: &str| crate::with_suffix(prefix, suffix);
        Self {
            color: with("_color.png"),
            depth: with("_depth.png"),
            mask: with("_mask.png"),
            coord: with("_coord.png"),
            meta: with("_meta.txt"),
            label: with("_label.pkl"),
        }
    }

    /// Replaces the depth file by CAMERA's composed depth (objects over the real background):
    /// `<root>/camera_full_depths/<relative>_composed.png`, with `relative` the image-list entry
    /// (`train/00000/0000`).
    pub fn with_composed_depth(mut self, root: &Path, relative: &str) -> Self {
        self.depth = root
            .join("camera_full_depths")
            .join(format!("{relative}_composed.png"));
        self
    }

    /// Whether the five per-frame files all exist (the official rule for using an image).
    pub fn complete(&self) -> bool {
        [
            &self.color,
            &self.depth,
            &self.mask,
            &self.coord,
            &self.meta,
        ]
        .iter()
        .all(|p| p.is_file())
    }
}

/// One NOCS frame, all maps of the same size.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Colour.
    pub color: RgbImage,
    /// Depth in millimetres (CAMERA sentinel mapped to 0).
    pub depth: DepthMap,
    /// Instance ids.
    pub mask: InstanceMask,
    /// NOCS coordinates.
    pub coord: CoordMap,
    /// Meta lines.
    pub meta: Vec<MetaEntry>,
}

impl Frame {
    /// Reads the five files of a frame and checks that the maps have one size.
    pub fn read(paths: &FramePaths) -> Result<Self, DataError> {
        let color = read_color(&paths.color)?;
        let depth = read_depth(&paths.depth, true)?;
        let mask = read_mask(&paths.mask)?;
        let coord = read_coord(&paths.coord)?;
        let meta = read_meta(&paths.meta)?;
        let size = (color.width, color.height);
        for (path, other) in [
            (&paths.depth, (depth.width, depth.height)),
            (&paths.mask, (mask.width, mask.height)),
            (&paths.coord, (coord.width, coord.height)),
        ] {
            if other != size {
                return Err(DataError::format(
                    path,
                    format!(
                        "size {}x{} differs from the colour image's {}x{}",
                        other.0, other.1, size.0, size.1
                    ),
                ));
            }
        }
        Ok(Self {
            color,
            depth,
            mask,
            coord,
            meta,
        })
    }

    /// Columns.
    pub fn width(&self) -> usize {
        self.color.width as usize
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.color.height as usize
    }
}

/// One instance of an SPD `_label.pkl`.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelInstance {
    /// NOCS class id.
    pub class_id: i64,
    /// Mask instance id.
    pub instance_id: i64,
    /// Model name.
    pub model: String,
    /// `[y1, x1, y2, x2]`.
    pub bbox: [i64; 4],
    /// NOCS-to-metric scale (the metric box diagonal).
    pub scale: f64,
    /// Rotation, object to OpenCV camera.
    pub rotation: Matrix3<f64>,
    /// Translation in metres.
    pub translation: Vector3<f64>,
    /// `size` (metric extents) when present.
    pub size: Option<Vector3<f64>>,
    /// `poses` (sRT) when present.
    pub pose: Option<Matrix4<f64>>,
    /// `handle_visibility` when present.
    pub handle_visible: Option<bool>,
}

/// Reads an SPD `_label.pkl`.
pub fn read_label(path: &Path) -> Result<Vec<LabelInstance>, DataError> {
    let value = dualpose_pickle::from_bytes(&read_file(path)?)
        .map_err(|e| DataError::format(path, format!("not a readable pickle: {e}")))?;
    parse_label(&value).map_err(|m| DataError::format(path, m))
}

pub(crate) fn parse_label(dict: &Value) -> Result<Vec<LabelInstance>, String> {
    let class_ids = integers(required(dict, "class_ids")?, "class_ids")?;
    let n = class_ids.len();
    let check = |key: &str, len: usize| {
        if len == n {
            Ok(())
        } else {
            Err(format!("`{key}` has {len} entries, `class_ids` has {n}"))
        }
    };
    let instance_ids = integers(required(dict, "instance_ids")?, "instance_ids")?;
    check("instance_ids", instance_ids.len())?;
    let models = strings(required(dict, "model_list")?, "model_list")?;
    check("model_list", models.len())?;
    let bboxes = rows(required(dict, "bboxes")?, "bboxes", 4)?;
    check("bboxes", bboxes.len())?;
    let scales = numbers(required(dict, "scales")?, "scales")?.0;
    check("scales", scales.len())?;
    let rotations = matrices(required(dict, "rotations")?, "rotations", 3, 3)?;
    check("rotations", rotations.len())?;
    let translations = rows(required(dict, "translations")?, "translations", 3)?;
    check("translations", translations.len())?;
    let optional_rows = |key: &str, width: usize| -> Result<Option<Vec<Vec<f64>>>, String> {
        match dict.get(key) {
            None | Some(Value::None) => Ok(None),
            Some(v) => {
                let r = rows(v, key, width)?;
                check(key, r.len())?;
                Ok(Some(r))
            }
        }
    };
    let sizes = optional_rows("size", 3)?;
    let handles = optional_rows("handle_visibility", 1)?;
    let poses = match dict.get("poses") {
        None | Some(Value::None) => None,
        Some(v) => {
            let m = matrices(v, "poses", 4, 4)?;
            check("poses", m.len())?;
            Some(m)
        }
    };
    Ok((0..n)
        .map(|i| LabelInstance {
            class_id: class_ids[i],
            instance_id: instance_ids[i],
            model: models[i].clone(),
            bbox: [0, 1, 2, 3].map(|k| bboxes[i][k] as i64),
            scale: scales[i],
            rotation: Matrix3::from_row_slice(&rotations[i]),
            translation: Vector3::from_column_slice(&translations[i]),
            size: sizes.as_ref().map(|s| Vector3::from_column_slice(&s[i])),
            pose: poses.as_ref().map(|p| Matrix4::from_row_slice(&p[i])),
            handle_visible: handles.as_ref().map(|h| h[i][0] != 0.0),
        })
        .collect())
}

/// One detection of a segmentation results pickle.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Predicted class id.
    pub class_id: i64,
    /// Score.
    pub score: f64,
    /// `[y1, x1, y2, x2]`.
    pub bbox: [i64; 4],
    /// `height * width` mask, row-major.
    pub mask: Vec<bool>,
}

/// The detections of one image, with the image size of the masks.
#[derive(Debug, Clone, PartialEq)]
pub struct Detections {
    /// `image_path` when present.
    pub image_path: Option<String>,
    /// Mask rows.
    pub height: usize,
    /// Mask columns.
    pub width: usize,
    /// The detections.
    pub detections: Vec<Detection>,
    /// The whole dict (for the ground-truth keys the evaluator reads).
    pub dict: Value,
}

/// Reads a detection pickle: DualPoseNet's segmentation results (`pred_class_ids`,
/// `pred_scores`, `pred_bboxes`, `pred_masks`) or SPD's Mask R-CNN results (`class_ids`,
/// `scores`, `rois`, `masks`); masks are `(H, W, M)` booleans.
pub fn read_detections(path: &Path) -> Result<Detections, DataError> {
    let value = dualpose_pickle::from_bytes(&read_file(path)?)
        .map_err(|e| DataError::format(path, format!("not a readable pickle: {e}")))?;
    parse_detections(value).map_err(|m| DataError::format(path, m))
}

/// The detections of a detection-pickle dict ([`read_detections`] without the file), or what is
/// wrong with it, naming the key.
pub fn parse_detections(dict: Value) -> Result<Detections, String> {
    let (classes, scores, boxes, masks) = if dict.get("pred_class_ids").is_some() {
        ("pred_class_ids", "pred_scores", "pred_bboxes", "pred_masks")
    } else {
        ("class_ids", "scores", "rois", "masks")
    };
    let class_ids = integers(required(&dict, classes)?, classes)?;
    let m = class_ids.len();
    let score_values = numbers(required(&dict, scores)?, scores)?.0;
    let box_rows = rows(required(&dict, boxes)?, boxes, 4)?;
    if score_values.len() != m || box_rows.len() != m {
        return Err(format!(
            "`{classes}` has {m} entries, `{scores}` {} and `{boxes}` {}",
            score_values.len(),
            box_rows.len()
        ));
    }
    let mask_array = required(&dict, masks)?
        .as_array()
        .ok_or_else(|| format!("`{masks}` is not an array"))?;
    let (height, width, count) = match mask_array.shape.as_slice() {
        [h, w, c] => (*h, *w, *c),
        [h, w] if m <= 1 => (*h, *w, 1),
        s => return Err(format!("`{masks}` has shape {s:?}, expected (H, W, M)")),
    };
    if count != m && !(m == 0 && count == 0) {
        return Err(format!("`{masks}` holds {count} masks for {m} detections"));
    }
    let flat = mask_array
        .to_bool()
        .map_err(|e| format!("`{masks}`: {e}"))?;
    let image_path = dict
        .get("image_path")
        .and_then(Value::as_str)
        .map(str::to_string);
    let detections = (0..m)
        .map(|k| Detection {
            class_id: class_ids[k],
            score: score_values[k],
            bbox: [0, 1, 2, 3].map(|j| box_rows[k][j] as i64),
            mask: (0..height * width).map(|p| flat[p * count + k]).collect(),
        })
        .collect();
    Ok(Detections {
        image_path,
        height,
        width,
        detections,
        dict,
    })
}

/// Reads an image list (one relative path per line, blank lines skipped).
pub fn read_image_list(path: &Path) -> Result<Vec<String>, DataError> {
    Ok(read_text(path)?
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect())
}

/// The frame prefix of a detection pickle's `image_path` (`data/CAMERA/val/00000/0000`) under
/// `root`: without the leading `data/`, matching the first folder case-insensitively
/// (DualPoseNet writes `camera/`). `None` when no such frame has a colour image.
pub fn find_frame(root: &Path, image_path: &str) -> Option<PathBuf> {
    let relative = image_path.strip_prefix("data/").unwrap_or(image_path);
    let direct = root.join(relative);
    if FramePaths::new(&direct).color.is_file() {
        return Some(direct);
    }
    let (first, rest) = relative.split_once('/')?;
    let entries = std::fs::read_dir(root).ok()?;
    entries.flatten().find_map(|entry| {
        let name = entry.file_name().to_string_lossy().into_owned();
        let candidate = root.join(name.as_str()).join(rest);
        (name.eq_ignore_ascii_case(first) && FramePaths::new(&candidate).color.is_file())
            .then_some(candidate)
    })
}

/// The frame's own instances of classes 1 to 6 (from `*_mask.png` and `*_meta.txt`) as
/// detections with score 1 and tight boxes, for evaluating with ground-truth masks. The mask must
/// be `width` x `height` (the colour image's size); otherwise the error names the mask file.
pub fn ground_truth_detections(
    paths: &FramePaths,
    width: u32,
    height: u32,
) -> Result<Vec<Detection>, DataError> {
    let mask = read_mask(&paths.mask)?;
    if (mask.width, mask.height) != (width, height) {
        return Err(DataError::format(
            &paths.mask,
            format!(
                "the mask is {}x{} but the colour image is {width}x{height}",
                mask.width, mask.height
            ),
        ));
    }
    let meta = read_meta(&paths.meta)?;
    let columns = mask.width as usize;
    let mut out = Vec::new();
    for entry in meta.iter().filter(|e| e.class_id > 0) {
        let bits: Vec<bool> = mask.ids.iter().map(|&id| id == entry.instance_id).collect();
        let mut b = [i64::MAX, i64::MAX, i64::MIN, i64::MIN];
        for (i, _) in bits.iter().enumerate().filter(|(_, on)| **on) {
            let (y, x) = ((i / columns) as i64, (i % columns) as i64);
            b = [b[0].min(y), b[1].min(x), b[2].max(y + 1), b[3].max(x + 1)];
        }
        if b[0] == i64::MAX {
            continue;
        }
        out.push(Detection {
            class_id: i64::from(entry.class_id),
            score: 1.0,
            bbox: b,
            mask: bits,
        });
    }
    Ok(out)
}
