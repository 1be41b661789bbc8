//! LineMOD as preprocessed by DenseFusion (`Linemod_preprocessed`): per-object folders with
//! `rgb/`, `depth/`, `mask/`, `gt.yml`, `info.yml`, `train.txt` / `test.txt`, the models
//! (`models/obj_XX.ply`, `models_info.yml`) and the SegNet masks.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dualpose_geometry::camera::Intrinsics;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};

use crate::nocs::{DepthMap, RgbImage, read_color};
use crate::png_io::{Samples, read_png};
use crate::{DataError, read_text};

/// One annotation of `gt.yml`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinemodPose {
    /// Object id.
    pub obj_id: u32,
    /// Rotation, model to camera (`cam_R_m2c`, row-major in the file).
    pub rotation: Matrix3<f64>,
    /// Translation in millimetres (`cam_t_m2c`).
    pub translation_mm: Vector3<f64>,
    /// `[x, y, w, h]`.
    pub bbox: [i64; 4],
}

/// Parses a YAML file (any style `yaml.dump` writes) into `T`, naming the file in errors.
fn yaml_file<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, DataError> {
    serde_saphyr::from_str(&read_text(path)?).map_err(|e| DataError::format(path, e.to_string()))
}

/// `n` finite numbers, or an error naming the key and the frame.
fn exactly<const N: usize>(
    path: &Path,
    values: &[f64],
    key: &str,
    frame: u32,
) -> Result<[f64; N], DataError> {
    <[f64; N]>::try_from(values)
        .ok()
        .filter(|v| v.iter().all(|x| x.is_finite()))
        .ok_or_else(|| {
            DataError::format(
                path,
                format!("frame {frame}: `{key}` must hold {N} numbers, all finite"),
            )
        })
}

/// One annotation as `gt.yml` writes it.
#[derive(serde::Deserialize)]
struct GtEntry {
    #[serde(rename = "cam_R_m2c")]
    rotation: Vec<f64>,
    #[serde(rename = "cam_t_m2c")]
    translation: Vec<f64>,
    obj_bb: Vec<f64>,
    obj_id: u32,
}

/// Reads `gt.yml`: frame id to its annotations.
pub fn read_gt(path: &Path) -> Result<BTreeMap<u32, Vec<LinemodPose>>, DataError> {
    let doc: BTreeMap<u32, Vec<GtEntry>> = yaml_file(path)?;
    let mut out = BTreeMap::new();
    for (frame, items) in doc {
        let mut poses = Vec::with_capacity(items.len());
        for item in items {
            let r = exactly::<9>(path, &item.rotation, "cam_R_m2c", frame)?;
            let t = exactly::<3>(path, &item.translation, "cam_t_m2c", frame)?;
            let bb = exactly::<4>(path, &item.obj_bb, "obj_bb", frame)?;
            if item.obj_id == 0 {
                return Err(DataError::format(
                    path,
                    format!("frame {frame}: `obj_id` 0 (objects are numbered from 1)"),
                ));
            }
            poses.push(LinemodPose {
                obj_id: item.obj_id,
                rotation: Matrix3::from_row_slice(&r),
                translation_mm: Vector3::new(t[0], t[1], t[2]),
                bbox: bb.map(|v| v as i64),
            });
        }
        out.insert(frame, poses);
    }
    Ok(out)
}

/// One frame of `info.yml`.
#[derive(serde::Deserialize)]
struct InfoEntry {
    #[serde(rename = "cam_K")]
    camera: Vec<f64>,
    #[serde(default = "unit_scale")]
    depth_scale: f64,
}

fn unit_scale() -> f64 {
    1.0
}

/// Reads `info.yml`: frame id to `(intrinsics from cam_K, depth_scale)`.
pub fn read_info(path: &Path) -> Result<BTreeMap<u32, (Intrinsics, f64)>, DataError> {
    let doc: BTreeMap<u32, InfoEntry> = yaml_file(path)?;
    let mut out = BTreeMap::new();
    for (frame, entry) in doc {
        let k = exactly::<9>(path, &entry.camera, "cam_K", frame)?;
        let intrinsics = Intrinsics {
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
        };
        out.insert(frame, (intrinsics, entry.depth_scale));
    }
    Ok(out)
}

/// One entry of `models_info.yml` (millimetres).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    /// Diameter.
    pub diameter: f64,
    /// Box minimum corner.
    pub min: Vector3<f64>,
    /// Box size.
    pub size: Vector3<f64>,
}

/// One model as `models_info.yml` writes it.
#[derive(serde::Deserialize)]
struct ModelEntry {
    diameter: f64,
    min_x: f64,
    min_y: f64,
    min_z: f64,
    size_x: f64,
    size_y: f64,
    size_z: f64,
}

/// Reads `models_info.yml`.
pub fn read_models_info(path: &Path) -> Result<BTreeMap<u32, ModelInfo>, DataError> {
    let doc: BTreeMap<u32, ModelEntry> = yaml_file(path)?;
    let mut out = BTreeMap::new();
    for (id, m) in doc {
        if !(m.diameter > 0.0 && m.diameter.is_finite()) {
            return Err(DataError::format(
                path,
                format!("model {id}: diameter {}", m.diameter),
            ));
        }
        out.insert(
            id,
            ModelInfo {
                diameter: m.diameter,
                min: Vector3::new(m.min_x, m.min_y, m.min_z),
                size: Vector3::new(m.size_x, m.size_y, m.size_z),
            },
        );
    }
    Ok(out)
}

/// Frame ids of `train.txt` / `test.txt`.
pub fn read_frame_list(path: &Path) -> Result<Vec<u32>, DataError> {
    read_text(path)?
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(|l| {
            l.parse()
                .map_err(|_| DataError::format(path, format!("`{l}` is not a frame id")))
        })
        .collect()
}

/// One frame of an object folder.
#[derive(Debug, Clone, PartialEq)]
pub struct LinemodFrame {
    /// Colour.
    pub color: RgbImage,
    /// Depth, millimetres.
    pub depth: DepthMap,
    /// Foreground mask (ground truth: all three channels 255; SegNet: the value 255, inside the
    /// crop box of its largest blob).
    pub mask: Vec<bool>,
}

/// The model of object `obj_id`: `<root>/models/obj_XX.ply` (vertices in millimetres).
pub fn model_path(root: &Path, obj_id: u32) -> PathBuf {
    let name = dualpose_geometry::datasets::linemod::object_name(obj_id);
    root.join("models").join(format!("{name}.ply"))
}

/// The files of frame `frame` of object `obj_id`: colour, depth and mask (the SegNet mask
/// `segnet_results/<XX>_label/<NNNN>_label.png` with `segnet`).
pub fn frame_paths(root: &Path, obj_id: u32, frame: u32, segnet: bool) -> [PathBuf; 3] {
    let dir = object_dir(root, obj_id);
    let mask = if segnet {
        root.join("segnet_results")
            .join(format!("{obj_id:02}_label"))
            .join(format!("{frame:04}_label.png"))
    } else {
        dir.join("mask").join(format!("{frame:04}.png"))
    };
    [
        dir.join("rgb").join(format!("{frame:04}.png")),
        dir.join("depth").join(format!("{frame:04}.png")),
        mask,
    ]
}

/// The object folder `data/<XX>` of a dataset root.
pub fn object_dir(root: &Path, obj_id: u32) -> PathBuf {
    root.join("data").join(format!("{obj_id:02}"))
}

fn read_mask_png(path: &Path) -> Result<(u32, u32, Vec<bool>), DataError> {
    let image = read_png(path)?;
    let Samples::U8(data) = &image.samples else {
        return Err(DataError::format(path, "a mask must be 8-bit"));
    };
    let mask = match image.channels {
        1 => data.iter().map(|&v| v == 255).collect(),
        c @ 3..=4 => data
            .chunks_exact(c)
            .map(|p| p[..3].iter().all(|&v| v == 255))
            .collect(),
        c => return Err(DataError::format(path, format!("a mask with {c} channels"))),
    };
    Ok((image.width, image.height, mask))
}

/// Reads frame `frame` of object `obj_id`; `segnet` takes the mask from
/// `segnet_results/<XX>_label/<NNNN>_label.png` (DenseFusion's `eval` mode), restricted as
/// DenseFusion does to the crop box of its largest blob ([`crate::densefusion::keep_largest_blob_box`]).
pub fn read_frame(
    root: &Path,
    obj_id: u32,
    frame: u32,
    segnet: bool,
) -> Result<LinemodFrame, DataError> {
    let [color_path, depth_path, mask_path] = frame_paths(root, obj_id, frame, segnet);
    let color = read_color(&color_path)?;
    let depth_png = read_png(&depth_path)?;
    let millimetres = match (&depth_png.samples, depth_png.channels) {
        (Samples::U16(d), 1) => d.clone(),
        _ => {
            return Err(DataError::format(
                &depth_path,
                "LineMOD depth must be 16-bit single-channel",
            ));
        }
    };
    let (mw, mh, mut mask) = read_mask_png(&mask_path)?;
    if segnet {
        crate::densefusion::keep_largest_blob_box(&mut mask, mw as usize);
    }
    for (path, size) in [
        (&depth_path, (depth_png.width, depth_png.height)),
        (&mask_path, (mw, mh)),
    ] {
        if size != (color.width, color.height) {
            return Err(DataError::format(
                path,
                "size differs from the colour image",
            ));
        }
    }
    Ok(LinemodFrame {
        depth: DepthMap {
            width: depth_png.width,
            height: depth_png.height,
            millimetres,
        },
        color,
        mask,
    })
}

/// A list of numbers in YAML flow style with fixed decimals (PyYAML reads `1e-05` without a dot
/// as a string, so exponents are never written).
fn flow(values: &[f64], decimals: usize) -> String {
    let items: Vec<String> = values.iter().map(|v| format!("{v:.decimals$}")).collect();
    format!("[{}]", items.join(", "))
}

/// `gt.yml` text for `frames` (frame id and its annotations), in the layout of DenseFusion's
/// preprocessed LineMOD: block lists of mappings with flow sequences.
pub fn format_gt(frames: &BTreeMap<u32, Vec<LinemodPose>>) -> String {
    let mut out = String::new();
    for (frame, poses) in frames {
        out.push_str(&format!("{frame}:\n"));
        for p in poses {
            let r: Vec<f64> = (0..9).map(|k| p.rotation[(k / 3, k % 3)]).collect();
            let t = [p.translation_mm.x, p.translation_mm.y, p.translation_mm.z];
            let bb: Vec<String> = p.bbox.iter().map(|v| v.to_string()).collect();
            out.push_str(&format!(
                "- cam_R_m2c: {}\n  cam_t_m2c: {}\n  obj_bb: [{}]\n  obj_id: {}\n",
                flow(&r, 8),
                flow(&t, 8),
                bb.join(", "),
                p.obj_id
            ));
        }
    }
    out
}

/// `info.yml` text: every frame's `cam_K` (row-major 3 x 3) and `depth_scale`.
pub fn format_info(frames: &[u32], intrinsics: &Intrinsics, depth_scale: f64) -> String {
    let k = [
        intrinsics.fx,
        0.0,
        intrinsics.cx,
        0.0,
        intrinsics.fy,
        intrinsics.cy,
        0.0,
        0.0,
        1.0,
    ];
    frames
        .iter()
        .map(|f| {
            format!(
                "{f}:\n  cam_K: {}\n  depth_scale: {depth_scale:.1}\n",
                flow(&k, 6)
            )
        })
        .collect()
}

/// `models_info.yml` text (millimetres), one flow mapping per model as the dataset writes it.
pub fn format_models_info(models: &BTreeMap<u32, ModelInfo>) -> String {
    models
        .iter()
        .map(|(id, m)| {
            format!(
                "{id}: {{diameter: {:.8}, min_x: {:.8}, min_y: {:.8}, min_z: {:.8}, size_x: {:.8}, size_y: {:.8}, size_z: {:.8}}}\n",
                m.diameter, m.min.x, m.min.y, m.min.z, m.size.x, m.size.y, m.size.z
            )
        })
        .collect()
}

/// `train.txt` / `test.txt` text: one four-digit frame id per line.
pub fn format_frame_list(frames: &[u32]) -> String {
    frames.iter().map(|f| format!("{f:04}\n")).collect()
}
