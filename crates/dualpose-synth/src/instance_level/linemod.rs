//! The LineMOD layout of DenseFusion's preprocessing (`Linemod_preprocessed`):
//!
//! ```text
//! data/<2-digit object>/rgb/<4-digit frame>.png, depth/<frame>.png (millimetres), mask/<frame>.png
//! data/<object>/gt.yml, info.yml, train.txt, test.txt
//! models/obj_<object>.ply (millimetres), models/models_info.yml (diameters)
//! synth.json                                            (written last)
//! ```
//!
//! Every frame is its own scene: the object of the folder, other objects and distractors as
//! clutter, and a camera aimed at the object from a random viewpoint. A fraction
//! `test_fraction` of each object's frames is listed in `test.txt`, the rest in `train.txt`.

use std::collections::BTreeMap;
use std::path::Path;

use dualpose_data::linemod::{
    LinemodPose, ModelInfo, format_frame_list, format_gt, format_info, format_models_info,
    object_dir,
};
use dualpose_data::png_io::{write_png_u8, write_png_u16};
use dualpose_data::write_atomically;
use dualpose_geometry::nalgebra::Vector3;
use rand::Rng;

use super::{
    Context, InstanceObject, InstanceSummary, apply_looks, choose_models, noisy_depth, object_bbox,
    object_summaries, run_parallel,
};
use crate::SynthConfig;
use crate::SynthError;
use crate::dataset::{create_dir, rng_for};
use crate::render::render;
use crate::scene::{layout, view_towards};

const WIDTH: usize = 640;
const HEIGHT: usize = 480;

/// What one frame contributes to the object's `gt.yml`.
struct FrameOutput {
    object: usize,
    frame: u32,
    pose: Option<LinemodPose>,
}

/// Renders and writes frame `frame` of object `object`.
fn write_frame(
    ctx: &Context,
    object: usize,
    frame: u32,
    global: usize,
) -> Result<FrameOutput, SynthError> {
    let config = ctx.config;
    let mut rng = rng_for(config.seed, 14, global as u64);
    let count = rng.random_range(config.objects.0..=config.objects.1);
    let distractors = rng.random_range(config.distractors.0..=config.distractors.1);
    let chosen = choose_models(
        ctx.objects.len(),
        count,
        distractors,
        Some(object),
        &mut rng,
    );
    let mut scene = layout(&ctx.models, &chosen, 4f64.to_radians(), &mut rng);
    apply_looks(&mut scene, ctx.objects);
    let target = scene.objects.iter().position(|p| p.model == object);
    let aim = target.map_or(Vector3::zeros(), |t| {
        let mut c = scene.objects[t].pose.translation;
        c.y = 0.25 * ctx.objects[object].diagonal();
        c
    });
    // Aimed at the object from 15 to 70 degrees of elevation, 0.5 to 1.0 m away.
    let camera = view_towards(
        aim,
        (15f64.to_radians(), 70f64.to_radians()),
        (0.5, 1.0),
        0.1,
        &mut rng,
    );
    let rendered = render(
        &ctx.models,
        &scene,
        &camera,
        &dualpose_geometry::datasets::linemod::CAMERA,
        (WIDTH, HEIGHT),
        2.0,
        &mut rng,
    );
    let dir = object_dir(ctx.out, u32::from(ctx.objects[object].label));
    let name = format!("{frame:04}.png");
    let (w, h) = (WIDTH as u32, HEIGHT as u32);
    write_png_u8(&dir.join("rgb").join(&name), w, h, 3, &rendered.color)?;
    let depth: Vec<u16> = noisy_depth(config, &rendered, &mut rng)
        .iter()
        .map(|&z| (z * 1000.0).round().clamp(0.0, 65535.0) as u16)
        .collect();
    write_png_u16(&dir.join("depth").join(&name), w, h, &depth)?;
    let mask: Vec<u8> = rendered
        .object
        .iter()
        .flat_map(|&o| {
            let on = target.is_some_and(|t| usize::from(o) == t);
            [if on { 255 } else { 0 }; 3]
        })
        .collect();
    write_png_u8(&dir.join("mask").join(&name), w, h, 3, &mask)?;
    let pose = target.map(|t| {
        let p = camera.object_pose(&scene.objects[t]);
        LinemodPose {
            obj_id: u32::from(ctx.objects[object].label),
            rotation: p.rotation,
            translation_mm: p.translation * 1000.0,
            bbox: object_bbox(&rendered, t),
        }
    });
    Ok(FrameOutput {
        object,
        frame,
        pose,
    })
}

/// The model files: `obj_<id>.ply` and `models_info.yml`, millimetres.
fn write_models(out: &Path, objects: &[InstanceObject]) -> Result<(), SynthError> {
    let dir = out.join("models");
    create_dir(&dir)?;
    let mut info = BTreeMap::new();
    for o in objects {
        let mm: Vec<Vector3<f64>> = o.points.iter().map(|p| p * 1000.0).collect();
        write_atomically(
            &dualpose_data::linemod::model_path(out, u32::from(o.label)),
            dualpose_data::ply::format_ply_vertices(&mm).as_bytes(),
        )?;
        let (lo, hi) = mm.iter().fold(
            (
                Vector3::repeat(f64::INFINITY),
                Vector3::repeat(f64::NEG_INFINITY),
            ),
            |(lo, hi), p| (lo.inf(p), hi.sup(p)),
        );
        let mut diameter: f64 = 0.0;
        for (i, a) in mm.iter().enumerate() {
            for b in &mm[i + 1..] {
                diameter = diameter.max((a - b).norm());
            }
        }
        info.insert(
            u32::from(o.label),
            ModelInfo {
                diameter,
                min: lo,
                size: hi - lo,
            },
        );
    }
    write_atomically(
        &dir.join("models_info.yml"),
        format_models_info(&info).as_bytes(),
    )?;
    Ok(())
}

/// Writes the LineMOD-style dataset (see the module documentation).
pub(super) fn generate(
    config: &SynthConfig,
    objects: &[InstanceObject],
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<InstanceSummary, SynthError> {
    let ctx = Context::new(config, objects, out);
    write_models(out, objects)?;
    let per_object = config.images.div_ceil(objects.len()).max(1);
    for o in objects {
        let dir = object_dir(out, u32::from(o.label));
        for sub in ["rgb", "depth", "mask"] {
            create_dir(&dir.join(sub))?;
        }
    }
    let outputs = run_parallel(per_object * objects.len(), config.threads, progress, |k| {
        write_frame(&ctx, k / per_object, (k % per_object) as u32, k)
    })?;
    let mut frames = [0; 3];
    let mut annotations = 0;
    for (index, o) in objects.iter().enumerate() {
        let mine: Vec<&FrameOutput> = outputs.iter().filter(|f| f.object == index).collect();
        let gt: BTreeMap<u32, Vec<LinemodPose>> = mine
            .iter()
            .map(|f| (f.frame, f.pose.iter().cloned().collect()))
            .collect();
        annotations += mine.iter().filter(|f| f.pose.is_some()).count();
        let ids: Vec<u32> = mine.iter().map(|f| f.frame).collect();
        // Test frames: a seeded choice of `test_fraction` of the object's frames.
        let mut rng = rng_for(config.seed, 15, index as u64);
        let (mut train, mut test) = (Vec::new(), Vec::new());
        for &id in &ids {
            if rng.random::<f64>() < config.test_fraction {
                test.push(id);
            } else {
                train.push(id);
            }
        }
        let dir = object_dir(out, u32::from(o.label));
        write_atomically(&dir.join("gt.yml"), format_gt(&gt).as_bytes())?;
        write_atomically(
            &dir.join("info.yml"),
            format_info(&ids, &dualpose_geometry::datasets::linemod::CAMERA, 1.0).as_bytes(),
        )?;
        write_atomically(&dir.join("train.txt"), format_frame_list(&train).as_bytes())?;
        write_atomically(&dir.join("test.txt"), format_frame_list(&test).as_bytes())?;
        frames[0] += train.len();
        frames[2] += test.len();
    }
    Ok(InstanceSummary {
        style: dualpose_geometry::datasets::Dataset::Linemod,
        frames,
        annotations,
        objects: object_summaries(objects),
        seconds: 0.0,
    })
}
