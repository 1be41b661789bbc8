//! Instance-level synthetic datasets: a fixed set of object instances (each with one size and
//! one look, some of them symmetric) seen in many cluttered scenes from random viewpoints, in the
//! exact file layouts of YCB-Video ([`ycb`]) and of DenseFusion's preprocessed LineMOD
//! ([`linemod`]). The same instances appear in the training and test frames (it is instance
//! level); the test frames are other scenes (other clutter) seen from other viewpoints.

pub mod linemod;
pub mod ycb;

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use dualpose_geometry::nalgebra::Vector3;
use rand::Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::SynthConfig;
use crate::dataset::rng_for;
use crate::mesh::{Mesh, Part, cuboid};
use crate::render::{NO_OBJECT, Rendered, gaussian};
use crate::scene::{Appearance, Layout, Model, appearance};
use crate::shapes::{ShapeClass, generate as generate_shape};
use dualpose_geometry::datasets::Dataset;

use crate::SynthError;

/// One object instance of the dataset.
#[derive(Debug, Clone)]
pub struct InstanceObject {
    /// YCB: the 1-based class index (the label value); LineMOD: the object id.
    pub label: u8,
    /// The dataset's name for it (`024_bowl`, `ape`).
    pub name: String,
    /// Whether the dataset evaluates it with ADD-S.
    pub symmetric: bool,
    /// Its mesh (NOCS-normalised, box diagonal `model.fixed_diagonal`).
    pub model: Model,
    /// Its one look.
    pub look: Appearance,
    /// Surface points in the model frame, metres (`points.xyz`, the PLY vertices).
    pub points: Vec<Vector3<f64>>,
}

impl InstanceObject {
    /// The metric box diagonal.
    pub fn diagonal(&self) -> f64 {
        self.model.fixed_diagonal.unwrap_or(1.0)
    }
}

/// What an object of the library is made from.
#[derive(Clone, Copy)]
enum Shape {
    /// A procedural instance of a NOCS category.
    Category(ShapeClass),
    /// A box with these half extents (uniformly coloured).
    Block([f64; 3]),
}

/// `(label, shape, diagonal in metres)` of the objects generated for each instance-level
/// dataset (none for a category-level one); their names and which are symmetric are the
/// catalogue's ([`object_name`], [`Dataset::is_symmetric`]). The symmetric ones are symmetric in
/// shape and uniformly coloured, as the datasets' flagged objects are.
fn specs(style: Dataset) -> Vec<(u8, Shape, f64)> {
    use ShapeClass::*;
    match style {
        Dataset::Ycb => vec![
            (1, Shape::Category(Can), 0.16),
            (5, Shape::Category(Bottle), 0.21),
            (14, Shape::Category(Mug), 0.14),
            (15, Shape::Category(Camera), 0.19),
            (13, Shape::Category(Bowl), 0.17),
            (21, Shape::Block([1.0, 0.75, 0.62]), 0.09),
        ],
        Dataset::Linemod => vec![
            (1, Shape::Category(Mug), 0.12),
            (2, Shape::Category(Camera), 0.22),
            (5, Shape::Category(Can), 0.19),
            (10, Shape::Block([1.0, 0.45, 0.7]), 0.16),
            (11, Shape::Category(Bottle), 0.17),
        ],
        Dataset::Nocs => Vec::new(),
    }
}

/// The catalogue's name of object `label` of `style` (YCB-Video: its `classes.txt` name,
/// LineMOD: `ape`, ...).
fn object_name(style: Dataset, label: u8) -> &'static str {
    use dualpose_geometry::datasets::{linemod, ycb};
    let name = match style {
        Dataset::Ycb => usize::from(label)
            .checked_sub(1)
            .and_then(|i| ycb::CLASSES.get(i).copied()),
        Dataset::Linemod => linemod::object_title(u32::from(label)),
        Dataset::Nocs => None,
    };
    name.unwrap_or("object")
}

/// Surface points drawn uniformly by area (`count` of them), scaled to metres.
fn surface_points<R: Rng + ?Sized>(
    mesh: &Mesh,
    scale: f64,
    count: usize,
    rng: &mut R,
) -> Vec<Vector3<f64>> {
    let corners = |t: &[u32; 3]| t.map(|i| mesh.vertices[i as usize]);
    let mut cumulative = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0;
    for t in &mesh.triangles {
        let [a, b, c] = corners(t);
        total += 0.5 * (b - a).cross(&(c - a)).norm();
        cumulative.push(total);
    }
    if total <= 0.0 {
        return mesh.vertices.iter().map(|v| v * scale).collect();
    }
    (0..count)
        .map(|_| {
            let u = rng.random::<f64>() * total;
            let k = cumulative
                .partition_point(|&c| c < u)
                .min(cumulative.len() - 1);
            let [a, b, c] = corners(&mesh.triangles[k]);
            let (mut s, mut t) = (rng.random::<f64>(), rng.random::<f64>());
            if s + t > 1.0 {
                (s, t) = (1.0 - s, 1.0 - t);
            }
            (a + (b - a) * s + (c - a) * t) * scale
        })
        .collect()
}

/// Model points per object (YCB's `points.xyz` hold 2,620).
const MODEL_POINTS: usize = 2000;

/// The objects of a style, drawn from `seed`: the same seed gives the same instances. With
/// `colours`, their colours come from that seed instead (the shapes stay `seed`'s).
pub fn object_library(style: Dataset, seed: u64, colours: Option<u64>) -> Vec<InstanceObject> {
    let mut rng = rng_for(seed, 10, 0);
    let mut recolour = colours.map(|c| rng_for(c, 16, 0));
    specs(style)
        .into_iter()
        .map(|(label, shape, diagonal)| {
            let (name, symmetric) = (
                object_name(style, label),
                style.is_symmetric(u32::from(label)),
            );
            let (class, mesh) = match shape {
                Shape::Category(class) => (class, generate_shape(class, &mut rng)),
                Shape::Block(h) => (
                    ShapeClass::Distractor,
                    cuboid(Vector3::new(h[0], h[1], h[2]), Part::Body).normalised(),
                ),
            };
            // The objects seed's draw is always made, so that the shapes after it stay the same.
            let mut look = appearance(class, &mut rng);
            if let Some(other) = recolour.as_mut() {
                look = appearance(class, other);
            }
            if symmetric {
                (look.label, look.detail) = (look.body, look.body);
            }
            let points = surface_points(&mesh, diagonal, MODEL_POINTS, &mut rng);
            InstanceObject {
                label,
                name: name.to_string(),
                symmetric,
                model: Model {
                    class,
                    name: name.to_string(),
                    synset: String::new(),
                    mesh,
                    fixed_diagonal: Some(diagonal),
                },
                look,
                points,
            }
        })
        .collect()
}

/// Distractor meshes shared by every scene (not annotated).
const DISTRACTORS: usize = 6;

/// The render library: the objects first (model index = object index), then distractors.
pub(crate) fn render_library(objects: &[InstanceObject], seed: u64) -> Vec<Model> {
    let mut rng = rng_for(seed, 11, 0);
    let mut models: Vec<Model> = objects.iter().map(|o| o.model.clone()).collect();
    for k in 0..DISTRACTORS {
        models.push(Model {
            class: ShapeClass::Distractor,
            name: format!("distractor_{k}"),
            synset: String::new(),
            mesh: generate_shape(ShapeClass::Distractor, &mut rng),
            fixed_diagonal: None,
        });
    }
    models
}

/// What every frame writer of a layout reads: the settings, the objects, the render library
/// ([`render_library`]) and the output folder.
pub(crate) struct Context<'a> {
    pub(crate) config: &'a SynthConfig,
    pub(crate) objects: &'a [InstanceObject],
    pub(crate) models: Vec<Model>,
    pub(crate) out: &'a Path,
}

impl<'a> Context<'a> {
    pub(crate) fn new(
        config: &'a SynthConfig,
        objects: &'a [InstanceObject],
        out: &'a Path,
    ) -> Self {
        Self {
            config,
            objects,
            models: render_library(objects, config.objects_seed()),
            out,
        }
    }
}

/// `count` distinct object indices and `distractors` distractor indices for a scene, the
/// indices of `first` (if any) leading.
pub(crate) fn choose_models<R: Rng + ?Sized>(
    objects: usize,
    count: usize,
    distractors: usize,
    first: Option<usize>,
    rng: &mut R,
) -> Vec<usize> {
    let mut order: Vec<usize> = (0..objects).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    if let Some(f) = first
        && let Some(at) = order.iter().position(|&o| o == f)
    {
        order.swap(0, at);
    }
    order.truncate(count.clamp(1, objects));
    for _ in 0..distractors {
        order.push(objects + rng.random_range(0..DISTRACTORS));
    }
    order
}

/// Gives every placed object its instance's look (distractors keep their random one).
pub(crate) fn apply_looks(layout: &mut Layout, objects: &[InstanceObject]) {
    for placement in &mut layout.objects {
        if let Some(o) = objects.get(placement.model) {
            placement.appearance = o.look;
        }
    }
}

/// Depth in metres per pixel (0 where nothing is hit), with the configured noise (standard
/// deviation `depth_noise_mm` at 1 m, growing with depth squared) and holes.
pub(crate) fn noisy_depth<R: Rng + ?Sized>(
    config: &SynthConfig,
    frame: &Rendered,
    rng: &mut R,
) -> Vec<f64> {
    let mut depth: Vec<f64> = frame
        .depth
        .iter()
        .map(|&z| {
            if !(z > 0.0 && z.is_finite()) {
                return 0.0;
            }
            let noise = config.depth_noise_mm * z * z * gaussian(rng) / 1000.0;
            (z + noise).max(0.0)
        })
        .collect();
    if config.depth_holes > 0.0 {
        for d in &mut depth {
            if rng.random::<f64>() < config.depth_holes {
                *d = 0.0;
            }
        }
    }
    depth
}

/// Pixels of each placed object in a rendered frame.
pub(crate) fn visible_pixels(frame: &Rendered, placed: usize) -> Vec<usize> {
    let mut counts = vec![0; placed];
    for &o in &frame.object {
        if o != NO_OBJECT
            && let Some(c) = counts.get_mut(usize::from(o))
        {
            *c += 1;
        }
    }
    counts
}

/// `[x, y, w, h]` of the pixels of object `index`, zeros when it is not seen.
pub(crate) fn object_bbox(frame: &Rendered, index: usize) -> [i64; 4] {
    let (mut lo, mut hi) = ((usize::MAX, usize::MAX), (0, 0));
    for (i, &o) in frame.object.iter().enumerate() {
        if usize::from(o) == index && o != NO_OBJECT {
            let (y, x) = (i / frame.width, i % frame.width);
            lo = (lo.0.min(x), lo.1.min(y));
            hi = (hi.0.max(x), hi.1.max(y));
        }
    }
    if lo.0 == usize::MAX {
        return [0; 4];
    }
    [
        lo.0 as i64,
        lo.1 as i64,
        (hi.0 + 1 - lo.0) as i64,
        (hi.1 + 1 - lo.1) as i64,
    ]
}

/// Runs `job(k)` for `0..count` on `threads` threads, calling `progress` after each; the first
/// error stops the run.
pub(crate) fn run_parallel<T: Send>(
    count: usize,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
    job: impl Fn(usize) -> Result<T, SynthError> + Sync,
) -> Result<Vec<T>, SynthError> {
    let done = AtomicUsize::new(0);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| SynthError::Config(format!("starting {threads} threads: {e}")))?;
    pool.install(|| {
        (0..count)
            .into_par_iter()
            .map(|k| {
                let out = job(k)?;
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, count);
                Ok(out)
            })
            .collect()
    })
}

/// One object of the manifest.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectSummary {
    /// Label value or object id.
    pub label: u8,
    /// Name.
    pub name: String,
    /// Evaluated with ADD-S.
    pub symmetric: bool,
    /// Box diagonal, metres.
    pub diagonal: f64,
}

/// What an instance-level generation wrote.
#[derive(Debug, Clone, Serialize)]
pub struct InstanceSummary {
    /// The layout: the dataset it imitates.
    pub style: Dataset,
    /// Frames per split: train, validation (YCB only), test.
    pub frames: [usize; 3],
    /// Annotated visible objects over all frames.
    pub annotations: usize,
    /// The objects.
    pub objects: Vec<ObjectSummary>,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// Where the generator writes the lists of the train, validation and test splits of `style`
/// (`-` for none).
pub fn split_lists(style: Dataset) -> [&'static str; 3] {
    match style {
        Dataset::Nocs => ["train_list.txt", "holdout_list.txt", "test_list.txt"],
        Dataset::Ycb => [
            "image_sets/train.txt",
            "image_sets/val.txt",
            "image_sets/keyframe.txt",
        ],
        Dataset::Linemod => ["data/*/train.txt", "-", "data/*/test.txt"],
    }
}

/// The writer of one instance-level layout's frames ([`ycb::generate`], [`linemod::generate`]).
type WriteFrames = fn(
    &SynthConfig,
    &[InstanceObject],
    &Path,
    &(dyn Fn(usize, usize) + Sync),
) -> Result<InstanceSummary, SynthError>;

/// Generates an instance-level dataset of `style` into `out` (missing or empty); a
/// category-level `style` is refused. Of
/// `config`, `images`, `seed`, `views_per_scene` (YCB frames per video), `test_fraction`,
/// `holdout_fraction` (YCB validation videos), `objects`, `distractors`, the depth noise and
/// `threads` apply.
pub fn generate_instance_level(
    style: Dataset,
    config: &SynthConfig,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<InstanceSummary, SynthError> {
    let write_frames: WriteFrames = match style {
        Dataset::Ycb => ycb::generate,
        Dataset::Linemod => linemod::generate,
        Dataset::Nocs => {
            return Err(SynthError::Config(format!(
                "style {style}: {} is category level; generate it with style camera or real",
                style.title()
            )));
        }
    };
    config.check()?;
    crate::dataset::check_output(out)?;
    let start = std::time::Instant::now();
    let objects = object_library(style, config.objects_seed(), config.colours_seed);
    let mut summary = write_frames(config, &objects, out, progress)?;
    summary.seconds = start.elapsed().as_secs_f64();
    let manifest = serde_json::json!({
        "generator": concat!("dualpose-synth ", env!("CARGO_PKG_VERSION")),
        "config": config,
        "summary": &summary,
    });
    let path = out.join("synth.json");
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| SynthError::Encode {
        path: path.clone(),
        message: e.to_string(),
    })?;
    dualpose_data::write_atomically(&path, text.as_bytes())?;
    Ok(summary)
}

/// The manifest entries of the objects.
pub(crate) fn object_summaries(objects: &[InstanceObject]) -> Vec<ObjectSummary> {
    objects
        .iter()
        .map(|o| ObjectSummary {
            label: o.label,
            name: o.name.clone(),
            symmetric: o.symmetric,
            diagonal: o.diagonal(),
        })
        .collect()
}
