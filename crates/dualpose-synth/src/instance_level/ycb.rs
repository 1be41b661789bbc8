//! The YCB-Video layout:
//!
//! ```text
//! data/<4-digit video>/<6-digit frame>-color.png, -depth.png (factor_depth 10000), -label.png, -meta.mat
//! models/<class name>/points.xyz                      (metres)
//! image_sets/classes.txt, train.txt, val.txt, keyframe.txt   (entries `0048/000001`)
//! synth.json                                          (written last)
//! ```
//!
//! A video is one scene (a subset of the objects and distractors on a table) seen from
//! `views_per_scene` random viewpoints. Training and validation videos are numbered from 0000,
//! test videos (the keyframes) from 0048 as in the dataset; each split has its own scenes.

use std::path::Path;

use dualpose_data::png_io::{write_png_u8, write_png_u16};
use dualpose_data::write_atomically;
use dualpose_data::ycb::{YcbMeta, YcbObject, format_points_xyz, write_meta};
use dualpose_geometry::datasets::ycb::{CAMERA_1, CLASSES};
use rand::Rng;

use super::{
    Context, InstanceObject, InstanceSummary, apply_looks, choose_models, noisy_depth,
    object_summaries, run_parallel, visible_pixels,
};
use crate::SynthConfig;
use crate::SynthError;
use crate::dataset::{create_dir, rng_for};
use crate::render::{NO_OBJECT, render};
use crate::scene::{Layout, Model, layout, view};

/// Depth PNG units per metre.
const FACTOR_DEPTH: f64 = 10000.0;
const WIDTH: usize = 640;
const HEIGHT: usize = 480;
/// The first test video, as in YCB-Video.
const FIRST_TEST_VIDEO: usize = 48;

/// Which list a video's frames go to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Split {
    Train,
    Val,
    Test,
}

/// One video of the plan.
struct Video {
    split: Split,
    number: usize,
    frames: usize,
}

fn plan(config: &SynthConfig) -> Vec<Video> {
    let n = config.images.div_ceil(config.views_per_scene);
    let n_test = if n < 2 {
        0
    } else {
        ((config.test_fraction * n as f64).round() as usize).clamp(1, n - 1)
    };
    let n_val = ((config.holdout_fraction * n as f64).round() as usize).min(n - n_test - 1);
    let n_train = n - n_test - n_val;
    let mut remaining = config.images;
    (0..n)
        .map(|k| {
            let split = if k < n_train {
                Split::Train
            } else if k < n_train + n_val {
                Split::Val
            } else {
                Split::Test
            };
            let number = if split == Split::Test {
                FIRST_TEST_VIDEO.max(n_train + n_val) + (k - n_train - n_val)
            } else {
                k
            };
            let frames = remaining.min(config.views_per_scene);
            remaining -= frames;
            Video {
                split,
                number,
                frames,
            }
        })
        .collect()
}

/// The scene of video `video`: 1 to all objects (within `config.objects`) and distractors.
fn video_layout(
    config: &SynthConfig,
    objects: &[InstanceObject],
    models: &[Model],
    video: usize,
) -> Layout {
    let mut rng = rng_for(config.seed, 12, video as u64);
    let count = rng.random_range(config.objects.0..=config.objects.1);
    let distractors = rng.random_range(config.distractors.0..=config.distractors.1);
    let chosen = choose_models(objects.len(), count, distractors, None, &mut rng);
    let mut scene = layout(models, &chosen, 4f64.to_radians(), &mut rng);
    apply_looks(&mut scene, objects);
    scene
}

fn entry(video: usize, frame: usize) -> String {
    format!("{video:04}/{:06}", frame + 1)
}

/// Renders and writes frame `frame` of `video`; returns the annotated objects.
fn write_frame(
    ctx: &Context,
    video: &Video,
    frame: usize,
    global: usize,
) -> Result<usize, SynthError> {
    let config = ctx.config;
    let scene = video_layout(config, ctx.objects, &ctx.models, video.number);
    let mut rng = rng_for(config.seed, 13, global as u64);
    let camera = view(
        &scene,
        (20f64.to_radians(), 70f64.to_radians()),
        (0.55, 1.1),
        &mut rng,
    );
    let rendered = render(
        &ctx.models,
        &scene,
        &camera,
        &CAMERA_1,
        (WIDTH, HEIGHT),
        2.0,
        &mut rng,
    );
    let prefix = ctx.out.join("data").join(entry(video.number, frame));
    if let Some(parent) = prefix.parent() {
        create_dir(parent)?;
    }
    let with = |suffix: &str| dualpose_data::with_suffix(&prefix, suffix);
    let (w, h) = (WIDTH as u32, HEIGHT as u32);
    write_png_u8(&with("-color.png"), w, h, 3, &rendered.color)?;
    let depth: Vec<u16> = noisy_depth(config, &rendered, &mut rng)
        .iter()
        .map(|&z| (z * FACTOR_DEPTH).round().clamp(0.0, 65535.0) as u16)
        .collect();
    write_png_u16(&with("-depth.png"), w, h, &depth)?;
    let label_of = |o: u16| {
        ctx.objects
            .get(
                scene
                    .objects
                    .get(usize::from(o))
                    .map_or(usize::MAX, |p| p.model),
            )
            .map_or(0, |obj| obj.label)
    };
    let label: Vec<u8> = rendered
        .object
        .iter()
        .map(|&o| if o == NO_OBJECT { 0 } else { label_of(o) })
        .collect();
    write_png_u8(&with("-label.png"), w, h, 1, &label)?;
    let seen = visible_pixels(&rendered, scene.objects.len());
    let annotated: Vec<YcbObject> = scene
        .objects
        .iter()
        .enumerate()
        .filter(|(k, p)| seen[*k] > 0 && p.model < ctx.objects.len())
        .map(|(_, p)| {
            let pose = camera.object_pose(p);
            YcbObject {
                class_index: ctx.objects[p.model].label,
                rotation: pose.rotation,
                translation: pose.translation,
            }
        })
        .collect();
    let meta = YcbMeta {
        objects: annotated,
        factor_depth: FACTOR_DEPTH,
        intrinsics: Some(CAMERA_1),
    };
    write_meta(&with("-meta.mat"), &meta)?;
    Ok(meta.objects.len())
}

fn write_models(out: &Path, objects: &[InstanceObject]) -> Result<(), SynthError> {
    for o in objects {
        let dir = out.join("models").join(&o.name);
        create_dir(&dir)?;
        write_atomically(
            &dir.join("points.xyz"),
            format_points_xyz(&o.points).as_bytes(),
        )?;
    }
    let sets = out.join("image_sets");
    create_dir(&sets)?;
    let classes: String = CLASSES.iter().map(|c| format!("{c}\n")).collect();
    write_atomically(&sets.join("classes.txt"), classes.as_bytes())?;
    Ok(())
}

fn write_lists(out: &Path, videos: &[Video]) -> Result<[usize; 3], SynthError> {
    let mut counts = [0; 3];
    for (k, (split, name)) in [
        (Split::Train, "train.txt"),
        (Split::Val, "val.txt"),
        (Split::Test, "keyframe.txt"),
    ]
    .into_iter()
    .enumerate()
    {
        let mut text = String::new();
        for v in videos.iter().filter(|v| v.split == split) {
            for f in 0..v.frames {
                text.push_str(&entry(v.number, f));
                text.push('\n');
                counts[k] += 1;
            }
        }
        write_atomically(&out.join("image_sets").join(name), text.as_bytes())?;
    }
    Ok(counts)
}

/// Writes the YCB-style dataset (see the module documentation).
pub(super) fn generate(
    config: &SynthConfig,
    objects: &[InstanceObject],
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<InstanceSummary, SynthError> {
    let ctx = Context::new(config, objects, out);
    write_models(out, objects)?;
    let videos = plan(config);
    let jobs: Vec<(usize, usize)> = videos
        .iter()
        .enumerate()
        .flat_map(|(v, video)| (0..video.frames).map(move |f| (v, f)))
        .collect();
    let annotations = run_parallel(jobs.len(), config.threads, progress, |k| {
        let (v, f) = jobs[k];
        write_frame(&ctx, &videos[v], f, k)
    })?;
    let frames = write_lists(out, &videos)?;
    Ok(InstanceSummary {
        style: dualpose_geometry::datasets::Dataset::Ycb,
        frames,
        annotations: annotations.iter().sum(),
        objects: object_summaries(objects),
        seconds: 0.0,
    })
}
