//! The dataset on disk: model files, frames, labels, segmentation results, lists and a manifest.
//!
//! Layout (NOCS / SPD / DualPoseNet conventions):
//!
//! ```text
//! CAMERA/{train,val}/<5-digit scene>/<4-digit view>_{color,depth,mask,coord}.png, _meta.txt, _label.pkl
//! Real/{train,test}/scene_<k>/<4-digit view>_...            (style real)
//! obj_models/{train,val}/<synset>/<model id>/{model.obj, bbox.txt}
//! obj_models/real_{train,test}/<name>.obj, <name>.txt, <name>_vertices.txt
//! segmentation_results/{CAMERA25,REAL275}/results_<split>_<scene>_<view>.pkl   (test split)
//! <CAMERA|Real>/{train,holdout,val|test}_list.txt
//! synth.json                                                 (written last)
//! ```
//!
//! The test split (`CAMERA/val`, `Real/test`) uses shape instances that no training image shows;
//! the holdout split has training instances in new scenes, for validation during training.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use dualpose_data::nocs::pickles::{
    AnnotatedObject, DetectedObject, label_value, segmentation_value, write_pickle,
};
use dualpose_data::nocs::{MetaEntry, ModelRef, Style, format_meta};
use dualpose_data::{DataError, write_atomically};
use dualpose_geometry::datasets::nocs::{CLASS_NAMES, CLASS_SYNSETS};
use dualpose_geometry::similarity::Similarity;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::SynthConfig;
use crate::SynthError;
use crate::frame_maps::write_frame_maps;
use crate::render::{Rendered, render};
use crate::scene::{Layout, Model, View, layout, view};
use crate::segmentation::{Visible, annotated, detections, visible_instances};
use crate::shapes::{ShapeClass, generate as generate_shape};

/// The three splits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training images (training instances).
    Train,
    /// Validation images: training instances in scenes no training image shows.
    Holdout,
    /// Test images: unseen instances (CAMERA25-like `val`, REAL275-like `test`).
    Test,
}

/// What was generated.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SynthSummary {
    /// Images per split: train, holdout, test.
    pub images: [usize; 3],
    /// Visible instances per class id (index 0 = distractors) over all images.
    pub instances: [usize; 7],
    /// Wall-clock seconds.
    pub seconds: f64,
}

impl SynthSummary {
    /// The file prefix of the first frame of the generated dataset in `root` of `style`: the
    /// first test image, or the first training image when the test split is empty (the frame
    /// `dualpose synth --preview` draws).
    pub fn first_frame(&self, root: &Path, style: Style) -> PathBuf {
        let (data, train, test) = style_folders(style);
        let split = if self.images[2] == 0 { train } else { test };
        root.join(data)
            .join(split)
            .join(scene_folder(style, 0))
            .join("0000")
    }
}

const WIDTH: usize = 640;
const HEIGHT: usize = 480;

/// A seeded generator for one purpose (`stream`) and item (`index`), independent of thread
/// scheduling.
pub(crate) fn rng_for(seed: u64, stream: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    rng.set_stream(index);
    rng
}

fn hex_id<R: Rng + ?Sized>(rng: &mut R) -> String {
    (0..32)
        .map(|_| char::from_digit(rng.random_range(0..16), 16).unwrap_or('0'))
        .collect()
}

struct Library {
    models: Vec<Model>,
    /// Per class id 1..=6: indices of training and of test instances; index 0: distractors.
    train: [Vec<usize>; 7],
    test: [Vec<usize>; 7],
}

const DISTRACTOR_SYNSETS: [&str; 4] = ["02954340", "02992529", "03211117", "00000000"];
const DISTRACTOR_MODELS: usize = 6;

fn build_library(config: &SynthConfig) -> Library {
    let mut rng = rng_for(config.objects_seed(), 0, 0);
    let mut models = Vec::new();
    let mut train: [Vec<usize>; 7] = Default::default();
    let mut test: [Vec<usize>; 7] = Default::default();
    for class in ShapeClass::OBJECTS {
        let id = class.id() as usize;
        for k in 0..config.train_models + config.test_models {
            let mesh = generate_shape(class, &mut rng);
            let is_test = k >= config.train_models;
            let (name, fixed) = match config.style {
                Style::Camera => (hex_id(&mut rng), None),
                Style::Real => {
                    let (lo, hi) = class.diagonal_range();
                    (
                        format!("{}_synth_{k:02}_norm", CLASS_NAMES[id]),
                        Some(rng.random_range(lo..hi)),
                    )
                }
            };
            (if is_test { &mut test } else { &mut train })[id].push(models.len());
            models.push(Model {
                class,
                name,
                synset: CLASS_SYNSETS[id].to_string(),
                mesh,
                fixed_diagonal: fixed,
            });
        }
    }
    for k in 0..DISTRACTOR_MODELS {
        let mesh = generate_shape(ShapeClass::Distractor, &mut rng);
        let name = match config.style {
            Style::Camera => hex_id(&mut rng),
            Style::Real => format!("distractor_{k:02}_norm"),
        };
        train[0].push(models.len());
        test[0].push(models.len());
        models.push(Model {
            class: ShapeClass::Distractor,
            name,
            synset: DISTRACTOR_SYNSETS[k % DISTRACTOR_SYNSETS.len()].to_string(),
            mesh,
            fixed_diagonal: None,
        });
    }
    Library {
        models,
        train,
        test,
    }
}

/// One scene of the plan.
#[derive(Debug, Clone)]
struct ScenePlan {
    split: Split,
    /// Folder name (`00012` or `scene_3`).
    folder: String,
    views: usize,
}

/// The folders of a style: the data root, and the train / test split folder names.
fn style_folders(style: Style) -> (&'static str, &'static str, &'static str) {
    match style {
        Style::Camera => ("CAMERA", "train", "val"),
        Style::Real => ("Real", "train", "test"),
    }
}

/// The folder of scene `number` of a split (`00012` or `scene_13`).
fn scene_folder(style: Style, number: usize) -> String {
    match style {
        Style::Camera => format!("{number:05}"),
        Style::Real => format!("scene_{}", number + 1),
    }
}

fn plan_scenes(config: &SynthConfig) -> Vec<ScenePlan> {
    let n = config.images.div_ceil(config.views_per_scene);
    let (n_test, n_holdout) = if n < 2 {
        (0, 0)
    } else {
        let test = ((config.test_fraction * n as f64).round() as usize).clamp(1, n - 1);
        let holdout = ((config.holdout_fraction * n as f64).round() as usize).min(n - 1 - test);
        (test, holdout)
    };
    let n_train = n - n_test - n_holdout;
    let mut plans = Vec::with_capacity(n);
    let mut remaining = config.images;
    for k in 0..n {
        let split = if k < n_train {
            Split::Train
        } else if k < n_train + n_holdout {
            Split::Holdout
        } else {
            Split::Test
        };
        // Train and holdout scenes share the train folder, numbered on; test scenes restart.
        let number = if split == Split::Test {
            k - n_train - n_holdout
        } else {
            k
        };
        let folder = scene_folder(config.style, number);
        let views = remaining.min(config.views_per_scene);
        remaining -= views;
        plans.push(ScenePlan {
            split,
            folder,
            views,
        });
    }
    plans
}

fn scene_layout(config: &SynthConfig, library: &Library, scene: usize, split: Split) -> Layout {
    let mut rng = rng_for(config.seed, 1, scene as u64);
    let pools = if split == Split::Test {
        &library.test
    } else {
        &library.train
    };
    let count = rng.random_range(config.objects.0..=config.objects.1);
    let distractors = rng.random_range(config.distractors.0..=config.distractors.1);
    let mut chosen = Vec::with_capacity(count + distractors);
    // Distinct classes first, so that every scene shows a variety of categories.
    let mut classes: Vec<usize> = (1..=6).collect();
    for i in (1..classes.len()).rev() {
        classes.swap(i, rng.random_range(0..=i));
    }
    for k in 0..count {
        let class = if k < classes.len() {
            classes[k]
        } else {
            rng.random_range(1..=6)
        };
        let pool = &pools[class];
        chosen.push(pool[rng.random_range(0..pool.len())]);
    }
    for _ in 0..distractors {
        chosen.push(pools[0][rng.random_range(0..pools[0].len())]);
    }
    let tilt = 4f64.to_radians();
    layout(&library.models, &chosen, tilt, &mut rng)
}

/// Writes the model files of every library model.
fn write_models(out: &Path, style: Style, library: &Library) -> Result<(), SynthError> {
    for (index, model) in library.models.iter().enumerate() {
        let in_train = library.train.iter().any(|p| p.contains(&index));
        let in_test = library.test.iter().any(|p| p.contains(&index));
        let splits = [(in_train, "train"), (in_test, "test")];
        for (used, split) in splits {
            if !used {
                continue;
            }
            match style {
                Style::Camera => {
                    let folder = if split == "train" { "train" } else { "val" };
                    let dir = out
                        .join("obj_models")
                        .join(folder)
                        .join(&model.synset)
                        .join(&model.name);
                    create_dir(&dir)?;
                    write_atomically(&dir.join("model.obj"), model.mesh.to_obj(true).as_bytes())?;
                    // The file's frame has z negated: its box is the NOCS box with z mirrored.
                    let (lo, hi) = model.mesh.bounds();
                    let bbox = format!(
                        "{:.6} {:.6} {:.6}\n{:.6} {:.6} {:.6}\n",
                        hi.x, hi.y, -lo.z, lo.x, lo.y, -hi.z
                    );
                    write_atomically(&dir.join("bbox.txt"), bbox.as_bytes())?;
                }
                Style::Real => {
                    let dir = out.join("obj_models").join(format!("real_{split}"));
                    create_dir(&dir)?;
                    let diagonal = model.fixed_diagonal.unwrap_or(1.0);
                    let e = model.mesh.extents() * diagonal;
                    write_atomically(
                        &dir.join(format!("{}.obj", model.name)),
                        model.mesh.to_obj(false).as_bytes(),
                    )?;
                    write_atomically(
                        &dir.join(format!("{}.txt", model.name)),
                        format!("{:.6} {:.6} {:.6}\n", e.x, e.y, e.z).as_bytes(),
                    )?;
                    let vertices: String = model
                        .mesh
                        .vertices
                        .iter()
                        .map(|v| format!("{:.6} {:.6} {:.6}\n", v.x, v.y, v.z))
                        .collect();
                    write_atomically(
                        &dir.join(format!("{}_vertices.txt", model.name)),
                        vertices.as_bytes(),
                    )?;
                }
            }
        }
    }
    Ok(())
}

pub(crate) fn create_dir(dir: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(dir).map_err(|e| SynthError::Data(DataError::io(dir, e)))
}

/// One image to generate.
struct ImageJob {
    scene: usize,
    view: usize,
    global: usize,
}

/// Per-image results for the summary.
struct ImageStats {
    split: Split,
    instances: [usize; 7],
}

struct Context<'a> {
    config: &'a SynthConfig,
    out: &'a Path,
    library: &'a Library,
    scenes: &'a [ScenePlan],
}

fn frame_prefix(ctx: &Context, scene: &ScenePlan, view: usize) -> (PathBuf, String) {
    let (root, train, test) = style_folders(ctx.config.style);
    let split_folder = if scene.split == Split::Test {
        test
    } else {
        train
    };
    let relative = format!("{split_folder}/{}/{view:04}", scene.folder);
    (ctx.out.join(root).join(&relative), relative)
}

/// Generates one image: its view, render, frame files, label pickle and (test split) the
/// segmentation result.
fn generate_image(ctx: &Context, job: &ImageJob) -> Result<ImageStats, SynthError> {
    let config = ctx.config;
    let plan = &ctx.scenes[job.scene];
    let layout = scene_layout(config, ctx.library, job.scene, plan.split);
    let mut rng = rng_for(config.seed, 2, job.global as u64);
    let intrinsics = config.style.intrinsics();
    let camera = choose_view(config.style, &layout, &mut rng);
    let frame = render(
        &ctx.library.models,
        &layout,
        &camera,
        &intrinsics,
        (WIDTH, HEIGHT),
        2.0,
        &mut rng,
    );
    let poses: Vec<Similarity> = layout
        .objects
        .iter()
        .map(|o| camera.object_pose(o))
        .collect();
    let visible = visible_instances(&ctx.library.models, &layout, &frame);

    let (prefix, _) = frame_prefix(ctx, plan, job.view);
    if let Some(parent) = prefix.parent() {
        create_dir(parent)?;
    }
    write_frame_maps(&prefix, config, &frame, &mut rng)?;
    let with = |suffix: &str| dualpose_data::with_suffix(&prefix, suffix);
    let meta = frame_meta(ctx, &layout);
    write_atomically(&with("_meta.txt"), format_meta(&meta).as_bytes())?;

    let objects: Vec<&Visible> = visible.iter().filter(|v| v.class_id > 0).collect();
    let annotated = annotated(&ctx.library.models, &layout, &poses, &objects);
    write_pickle(&with("_label.pkl"), &label_value(&annotated))?;

    if plan.split == Split::Test {
        let detected = detections(&objects, &frame, config.detection_noise, &mut rng);
        write_segmentation(ctx, plan, job, &annotated, &detected, &frame)?;
    }
    let mut instances = [0usize; 7];
    for v in &visible {
        if v.pixels > 0 {
            instances[v.class_id as usize] += 1;
        }
    }
    Ok(ImageStats {
        split: plan.split,
        instances,
    })
}

/// A view of `layout` for `style`'s elevations and distances. Views whose objects would be
/// wider than 560 or taller than 420 pixels are redrawn (the official pipeline drops images
/// with boxes beyond 600 x 440), and so are views that leave an object's centre outside the
/// image, up to 20 times.
fn choose_view<R: Rng + ?Sized>(style: Style, layout: &Layout, rng: &mut R) -> View {
    let intrinsics = style.intrinsics();
    let (elevation, distance) = match style {
        Style::Camera => ((20f64.to_radians(), 70f64.to_radians()), (0.6, 1.2)),
        Style::Real => ((25f64.to_radians(), 65f64.to_radians()), (0.55, 1.0)),
    };
    let mut camera = view(layout, elevation, distance, rng);
    for _ in 0..20 {
        let fits = layout.objects.iter().all(|o| {
            let pose = camera.object_pose(o);
            let z = pose.translation.z.max(1e-3);
            let radius = 0.5 * pose.scale / z;
            let inside = intrinsics.project(&pose.translation).is_some_and(|(u, v)| {
                (0.0..WIDTH as f64).contains(&u) && (0.0..HEIGHT as f64).contains(&v)
            });
            inside && 2.0 * radius * intrinsics.fx < 560.0 && 2.0 * radius * intrinsics.fy < 420.0
        });
        if fits {
            break;
        }
        camera = view(layout, elevation, distance, rng);
    }
    camera
}

/// The meta lines of `layout`'s objects (instance id = index + 1).
fn frame_meta(ctx: &Context, layout: &Layout) -> Vec<MetaEntry> {
    layout
        .objects
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let model = &ctx.library.models[o.model];
            MetaEntry {
                instance_id: (i + 1) as u8,
                class_id: model.class.id(),
                model: match ctx.config.style {
                    Style::Camera => ModelRef::Camera {
                        synset: model.synset.clone(),
                        model_id: model.name.clone(),
                    },
                    Style::Real => ModelRef::Real {
                        name: model.name.clone(),
                    },
                },
            }
        })
        .collect()
}

/// Writes the segmentation-result pickle of a test image (`segmentation_results/<set>/`).
fn write_segmentation(
    ctx: &Context,
    plan: &ScenePlan,
    job: &ImageJob,
    annotated: &[AnnotatedObject],
    detected: &[DetectedObject],
    frame: &Rendered,
) -> Result<(), SynthError> {
    let (root, _, test) = style_folders(ctx.config.style);
    let (set, split_name) = match ctx.config.style {
        Style::Camera => ("CAMERA25", "val"),
        Style::Real => ("REAL275", "test"),
    };
    let dir = ctx.out.join("segmentation_results").join(set);
    create_dir(&dir)?;
    let file = dir.join(format!(
        "results_{split_name}_{}_{:04}.pkl",
        plan.folder, job.view
    ));
    let image_path = format!("data/{root}/{test}/{}/{:04}", plan.folder, job.view);
    let value = segmentation_value(
        image_path,
        job.global as i64,
        annotated,
        detected,
        frame.width,
        frame.height,
    );
    write_pickle(&file, &value)?;
    Ok(())
}

pub(crate) fn check_output(out: &Path) -> Result<(), SynthError> {
    match std::fs::read_dir(out) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                return Err(SynthError::OutputNotEmpty {
                    path: out.to_path_buf(),
                });
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => create_dir(out),
        Err(e) => Err(SynthError::Data(DataError::io(out, e))),
    }
}

/// Generates the dataset into `out` (which must be missing or empty), calling `progress(done,
/// total)` after each image. Images are independent and seeded by their index, so the output
/// does not depend on the number of threads.
pub fn generate(
    config: &SynthConfig,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SynthSummary, SynthError> {
    config.check()?;
    check_output(out)?;
    let start = Instant::now();
    let library = build_library(config);
    write_models(out, config.style, &library)?;
    let scenes = plan_scenes(config);
    let mut jobs = Vec::with_capacity(config.images);
    for (scene, plan) in scenes.iter().enumerate() {
        for view in 0..plan.views {
            jobs.push(ImageJob {
                scene,
                view,
                global: jobs.len(),
            });
        }
    }
    let ctx = Context {
        config,
        out,
        library: &library,
        scenes: &scenes,
    };
    let done = AtomicUsize::new(0);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.threads.max(1))
        .build()
        .map_err(|e| SynthError::Config(format!("starting {} threads: {e}", config.threads)))?;
    // Images in parallel; the first error stops the others (rayon's short-circuiting collect).
    let stats: Vec<ImageStats> = pool.install(|| {
        jobs.par_iter()
            .map(|job| {
                let s = generate_image(&ctx, job)?;
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, jobs.len());
                Ok(s)
            })
            .collect::<Result<_, SynthError>>()
    })?;
    let mut summary = SynthSummary {
        images: [0; 3],
        instances: [0; 7],
        seconds: 0.0,
    };
    for s in &stats {
        summary.images[s.split as usize] += 1;
        for (total, n) in summary.instances.iter_mut().zip(s.instances) {
            *total += n;
        }
    }
    write_lists(&ctx)?;
    summary.seconds = start.elapsed().as_secs_f64();
    write_manifest(out, config, &summary, &scenes)?;
    Ok(summary)
}

fn write_lists(ctx: &Context) -> Result<(), SynthError> {
    let (root, _, test) = style_folders(ctx.config.style);
    let names = [
        (Split::Train, "train_list.txt".to_string()),
        (Split::Holdout, "holdout_list.txt".to_string()),
        (Split::Test, format!("{test}_list.txt")),
    ];
    create_dir(&ctx.out.join(root))?;
    for (split, name) in names {
        let mut text = String::new();
        for plan in ctx.scenes.iter().filter(|p| p.split == split) {
            for view in 0..plan.views {
                text.push_str(&frame_prefix(ctx, plan, view).1);
                text.push('\n');
            }
        }
        write_atomically(&ctx.out.join(root).join(name), text.as_bytes())?;
    }
    Ok(())
}

/// The manifest, written last: its presence marks a complete dataset.
#[derive(Serialize)]
struct Manifest<'a> {
    generator: &'static str,
    config: &'a SynthConfig,
    summary: &'a SynthSummary,
    classes: [&'static str; 7],
    splits: serde_json::Value,
}

fn write_manifest(
    out: &Path,
    config: &SynthConfig,
    summary: &SynthSummary,
    scenes: &[ScenePlan],
) -> Result<(), SynthError> {
    let (root, train, test) = style_folders(config.style);
    let folders = |split: Split| -> Vec<String> {
        scenes
            .iter()
            .filter(|p| p.split == split)
            .map(|p| {
                let f = if split == Split::Test { test } else { train };
                format!("{root}/{f}/{}", p.folder)
            })
            .collect()
    };
    let manifest = Manifest {
        generator: concat!("dualpose-synth ", env!("CARGO_PKG_VERSION")),
        config,
        summary,
        classes: CLASS_NAMES,
        splits: serde_json::json!({
            "train": {"list": format!("{root}/train_list.txt"), "scenes": folders(Split::Train)},
            "holdout": {"list": format!("{root}/holdout_list.txt"), "scenes": folders(Split::Holdout)},
            "test": {"list": format!("{root}/{test}_list.txt"), "scenes": folders(Split::Test)},
        }),
    };
    let path = out.join("synth.json");
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| SynthError::Encode {
        path: path.clone(),
        message: e.to_string(),
    })?;
    write_atomically(&path, text.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segmentation::morph;

    #[test]
    fn scene_plan_covers_every_image_and_keeps_a_test_split() {
        let config = SynthConfig::new(Style::Camera, 95, 1);
        let plans = plan_scenes(&config);
        assert_eq!(plans.iter().map(|p| p.views).sum::<usize>(), 95);
        assert_eq!(plans.len(), 10);
        let test: Vec<_> = plans.iter().filter(|p| p.split == Split::Test).collect();
        assert_eq!(test.len(), 2);
        assert_eq!(test[0].folder, "00000");
        assert_eq!(
            plans.iter().filter(|p| p.split == Split::Holdout).count(),
            1
        );
        let single = plan_scenes(&SynthConfig::new(Style::Real, 3, 1));
        assert_eq!(single.len(), 1);
        assert_eq!(single[0].split, Split::Train);
        assert_eq!(single[0].folder, "scene_1");
    }

    #[test]
    fn settings_are_checked() {
        let mut config = SynthConfig::new(Style::Camera, 0, 1);
        assert!(config.check().unwrap_err().to_string().contains("images"));
        config.images = 5;
        config.objects = (4, 2);
        assert!(config.check().unwrap_err().to_string().contains("objects"));
    }

    #[test]
    fn a_mug_handle_is_visible_from_its_side_only() {
        use crate::scene::{Appearance, Placement, View};
        use dualpose_geometry::nalgebra::{Matrix3, Vector3};
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mug = Model {
            class: ShapeClass::Mug,
            name: "mug".into(),
            synset: CLASS_SYNSETS[6].into(),
            mesh: generate_shape(ShapeClass::Mug, &mut rng),
            fixed_diagonal: None,
        };
        let library = Library {
            models: vec![mug],
            train: Default::default(),
            test: Default::default(),
        };
        let grey = [0.5; 3];
        let scene = Layout {
            objects: vec![Placement {
                model: 0,
                pose: Similarity {
                    scale: 0.15,
                    rotation: Matrix3::identity(),
                    translation: Vector3::new(0.0, 0.07, 0.0),
                },
                appearance: Appearance {
                    body: grey,
                    label: grey,
                    detail: grey,
                    stripes: 4.0,
                    gloss: 0.0,
                },
            }],
            table: (grey, grey, 0.1),
            wall: grey,
        };
        let target = Vector3::new(0.0, 0.07, 0.0);
        let light = Vector3::new(0.0, -1.0, -0.5);
        let mut handle_visible = |position: Vector3<f64>| {
            let camera = View::look_at(position, target, light);
            let frame = render(
                &library.models,
                &scene,
                &camera,
                &Style::Camera.intrinsics(),
                (640, 480),
                0.0,
                &mut rng,
            );
            let visible = visible_instances(&library.models, &scene, &frame);
            assert_eq!(visible.len(), 1);
            visible[0].handle_visible
        };
        // The handle points to +x: seen from +x (and from the side), hidden behind the body from -x.
        assert!(handle_visible(Vector3::new(0.8, 0.15, 0.0)));
        assert!(handle_visible(Vector3::new(0.0, 0.15, 0.8)));
        assert!(!handle_visible(Vector3::new(-0.8, 0.1, 0.0)));
    }

    #[test]
    fn morphology_grows_and_shrinks() {
        let mut mask = vec![false; 25];
        mask[12] = true;
        let grown = morph(&mask, 5, 5, 1);
        assert_eq!(grown.iter().filter(|m| **m).count(), 9);
        assert_eq!(morph(&grown, 5, 5, -1), mask);
        assert_eq!(
            dualpose_data::nocs::pickles::mask_bbox(&grown, 5),
            [1, 1, 4, 4]
        );
    }
}
