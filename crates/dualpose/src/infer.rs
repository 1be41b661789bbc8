//! `dualpose infer`: poses, sizes and 3D boxes for the masked objects of one RGB-D frame, as
//! JSON, and an overlay of the projected boxes and axes on the colour image.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use dualpose_data::instance::masked_pixels;
use dualpose_data::nocs::{CLASS_NAMES, read_color, read_depth, read_mask, read_meta};
use dualpose_geometry::camera::Intrinsics;
use dualpose_geometry::iou::transformed_corners;
use dualpose_geometry::nalgebra::Vector3;
use dualpose_model::infer::{InferConfig, predict_instance, refine_prediction};
use dualpose_model::refine::RefineConfig;
use dualpose_plot::Image;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::backend::device_for;
use crate::checkpoint;

/// Options of `dualpose infer`.
#[derive(Debug, Args)]
pub struct InferArgs {
    /// A checkpoint folder, its `model.bpk`, or a run folder.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Colour image (8-bit RGB or RGBA PNG).
    #[arg(long)]
    color: PathBuf,
    /// Depth image: 16-bit millimetres, or the CAMERA 3-channel encoding.
    #[arg(long)]
    depth: PathBuf,
    /// Instance mask: ids per pixel (0 and 255 background), or a binary 0 / 255 mask (one object).
    #[arg(long)]
    mask: PathBuf,
    /// Optional NOCS `*_meta.txt` giving each instance id its class.
    #[arg(long)]
    meta: Option<PathBuf>,
    /// Camera intrinsics `fx,fy,cx,cy` (pixels).
    #[arg(long, value_parser = parse_intrinsics)]
    intrinsics: Intrinsics,
    /// Refine each instance (lr 1e-6, epsilon 5e-5, 50 iterations at most).
    #[arg(long)]
    refine: bool,
    /// Overlay PNG to write.
    #[arg(long, default_value = "overlay.png")]
    overlay: PathBuf,
    /// Backend.
    #[arg(long, default_value = "flex")]
    backend: String,
}

fn parse_intrinsics(text: &str) -> Result<Intrinsics, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .map_err(|_| format!("`{t}` is not a number"))
        })
        .collect::<Result<_, _>>()?;
    let [fx, fy, cx, cy] = v[..] else {
        return Err(format!("expected fx,fy,cx,cy (4 numbers), got {}", v.len()));
    };
    let k = Intrinsics { fx, fy, cx, cy };
    if !k.is_valid() {
        return Err(format!(
            "invalid intrinsics {text} (finite, positive focal lengths)"
        ));
    }
    Ok(k)
}

/// One object of the output.
#[derive(Debug, Serialize)]
pub struct ObjectPose {
    instance_id: u8,
    class_id: Option<u8>,
    class: Option<String>,
    points: usize,
    passes: usize,
    /// `[[s R, t], [0, 0, 0, 1]]`, row-major, OpenCV camera frame, metres.
    pose: [[f64; 4]; 4],
    rotation: [[f64; 3]; 3],
    translation: [f64; 3],
    /// The metric box diagonal.
    scale: f64,
    /// Metric box extents (metres).
    size: [f64; 3],
    /// The 8 box corners in the camera frame (NOCS order).
    box_corners: [[f64; 3]; 8],
    refinement: Option<(f32, f32, usize)>,
}

const EDGES: [(usize, usize); 12] = [
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

fn palette(k: usize) -> [u8; 3] {
    const P: [[u8; 3]; 6] = [
        [255, 200, 0],
        [0, 220, 255],
        [255, 80, 200],
        [120, 255, 60],
        [255, 140, 40],
        [180, 120, 255],
    ];
    P[k % P.len()]
}

/// Runs `dualpose infer`.
pub fn run(args: InferArgs) -> Result<()> {
    let color = read_color(&args.color)?;
    let depth = read_depth(&args.depth, true)?;
    let mask = read_mask(&args.mask)?;
    let size = (color.width, color.height);
    for (path, other) in [
        (&args.depth, (depth.width, depth.height)),
        (&args.mask, (mask.width, mask.height)),
    ] {
        if other != size {
            bail!(
                "{} is {}x{} but the colour image {} is {}x{}",
                path.display(),
                other.0,
                other.1,
                args.color.display(),
                size.0,
                size.1
            );
        }
    }
    let mut ids: Vec<u8> = mask
        .ids
        .iter()
        .copied()
        .filter(|&v| v != 0 && v != 255)
        .collect();
    ids.sort_unstable();
    ids.dedup();
    let binary = ids.is_empty() && mask.ids.contains(&255) && mask.ids.contains(&0);
    if binary {
        ids.push(255);
    }
    if ids.is_empty() {
        bail!(
            "{}: no instance in the mask (every pixel is background)",
            args.mask.display()
        );
    }
    let classes = match &args.meta {
        Some(path) => read_meta(path)?,
        None => Vec::new(),
    };
    let dir = checkpoint::resolve(&args.checkpoint)?;
    let base = device_for(&args.backend)?;
    let (model, state) = checkpoint::load_model(&dir, &base)?;
    let refine_model = checkpoint::load_for_refinement(&dir, &base, args.refine)?;
    let infer = InferConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut objects = Vec::new();
    let mut overlay = Image::from_rgb(color.width, color.height, color.data.clone())
        .context("the colour image has an unexpected size")?;
    for (k, &id) in ids.iter().enumerate() {
        let pixels = masked_pixels(
            &color,
            &depth,
            |i| mask.ids[i] == id,
            None,
            &args.intrinsics,
        );
        if pixels.len() <= infer.min_points {
            eprintln!(
                "instance {id}: {} pixels with depth, too few for a pose (more than {} needed); skipped",
                pixels.len(),
                infer.min_points
            );
            continue;
        }
        let (flipped, colours) = pixels.network_points();
        let mut prediction = predict_instance(
            &model,
            &state.model,
            &flipped,
            &colours,
            &infer,
            &mut rng,
            &base,
        )?;
        if let Some((ad_model, ad)) = &refine_model {
            refine_prediction(ad_model, &mut prediction, &RefineConfig::default(), ad)?;
        }
        let pose = prediction.pose;
        let m = pose.to_matrix();
        let unit = Vector3::new(
            prediction.scales[0],
            prediction.scales[1],
            prediction.scales[2],
        );
        let corners = transformed_corners(&m, &unit);
        let class_id = classes
            .iter()
            .find(|e| e.instance_id == id)
            .map(|e| e.class_id);
        let colour = palette(k);
        let project = |p: &Vector3<f64>| {
            args.intrinsics
                .project(p)
                .map(|(u, v)| (u.round() as i64, v.round() as i64))
        };
        for (a, b) in EDGES {
            if let (Some(pa), Some(pb)) = (project(&corners[a]), project(&corners[b])) {
                overlay.line(pa, pb, colour, 2);
            }
        }
        let centre = pose.translation;
        let half = unit * pose.scale / 2.0;
        for (axis, rgb) in [(0usize, [255, 0, 0]), (1, [0, 255, 0]), (2, [0, 80, 255])] {
            let tip = centre + pose.rotation.column(axis) * half[axis];
            if let (Some(pa), Some(pb)) = (project(&centre), project(&tip)) {
                overlay.line(pa, pb, rgb, 3);
            }
        }
        if let Some((u, v)) = project(&corners[0]) {
            let label = class_id
                .and_then(|c| CLASS_NAMES.get(usize::from(c)))
                .map_or(format!("#{id}"), |n| format!("#{id} {n}"));
            overlay.text(&label, u, v - 10, colour);
        }
        objects.push(ObjectPose {
            instance_id: id,
            class_id,
            class: class_id
                .and_then(|c| CLASS_NAMES.get(usize::from(c)))
                .map(|s| s.to_string()),
            points: pixels.len(),
            passes: prediction.passes,
            pose: [0, 1, 2, 3].map(|r| [0, 1, 2, 3].map(|c| m[(r, c)])),
            rotation: [0, 1, 2].map(|r| [0, 1, 2].map(|c| pose.rotation[(r, c)])),
            translation: [pose.translation.x, pose.translation.y, pose.translation.z],
            scale: pose.scale,
            size: [0, 1, 2].map(|j| unit[j] * pose.scale),
            box_corners: corners.map(|c| [c.x, c.y, c.z]),
            refinement: prediction.refinement,
        });
    }
    overlay
        .save_png(&args.overlay)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", args.overlay.display()))?;
    println!("{}", serde_json::to_string_pretty(&objects)?);
    eprintln!("overlay: {}", args.overlay.display());
    Ok(())
}
