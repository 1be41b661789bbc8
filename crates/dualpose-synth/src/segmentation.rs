//! What a rendered frame shows: its visible instances, their annotations for the label pickles,
//! and the detections of the segmentation-result pickles (the ground truth, or perturbed).

use rand::Rng;

use dualpose_data::nocs::pickles::{AnnotatedObject, DetectedObject};
use dualpose_geometry::similarity::Similarity;

use crate::mesh::Part;
use crate::render::{NO_OBJECT, Rendered};
use crate::scene::{Layout, Model};
use crate::shapes::ShapeClass;

/// One visible instance of a rendered frame.
pub(crate) struct Visible {
    pub(crate) index: usize,
    pub(crate) class_id: u8,
    pub(crate) pixels: usize,
    pub(crate) bbox: [i32; 4],
    pub(crate) handle_visible: bool,
}

pub(crate) fn visible_instances(
    models: &[Model],
    layout: &Layout,
    frame: &Rendered,
) -> Vec<Visible> {
    let n = layout.objects.len();
    let mut count = vec![0usize; n];
    let mut handle = vec![0usize; n];
    let mut bbox = vec![[i32::MAX, i32::MAX, i32::MIN, i32::MIN]; n];
    for (index, &o) in frame.object.iter().enumerate() {
        if o == NO_OBJECT {
            continue;
        }
        let o = o as usize;
        count[o] += 1;
        if frame.part[index] == Part::Handle {
            handle[o] += 1;
        }
        let (y, x) = ((index / frame.width) as i32, (index % frame.width) as i32);
        let b = &mut bbox[o];
        *b = [b[0].min(y), b[1].min(x), b[2].max(y + 1), b[3].max(x + 1)];
    }
    (0..n)
        .filter(|&o| count[o] > 0)
        .map(|o| {
            let class = models[layout.objects[o].model].class;
            Visible {
                index: o,
                class_id: class.id(),
                pixels: count[o],
                bbox: bbox[o],
                handle_visible: class != ShapeClass::Mug || handle[o] >= 10.max(count[o] / 50),
            }
        })
        .collect()
}

/// The pickles' view of the visible objects of classes 1 to 6.
pub(crate) fn annotated(
    models: &[Model],
    layout: &Layout,
    poses: &[Similarity],
    visible: &[&Visible],
) -> Vec<AnnotatedObject> {
    visible
        .iter()
        .map(|v| {
            let model = &models[layout.objects[v.index].model];
            let extents = model.mesh.extents();
            AnnotatedObject {
                class_id: v.class_id,
                instance_id: v.index as i64 + 1,
                model: model.name.clone(),
                bbox: v.bbox,
                pose: poses[v.index],
                extents: [extents[0], extents[1], extents[2]],
                handle_visible: v.handle_visible,
            }
        })
        .collect()
}

/// A mask grown (`radius > 0`) or shrunk (`radius < 0`) by a square structuring element.
pub(crate) fn morph(mask: &[bool], width: usize, height: usize, radius: i32) -> Vec<bool> {
    let grow = radius > 0;
    let r = radius.unsigned_abs() as i64;
    let mut out = mask.to_vec();
    for y in 0..height as i64 {
        for x in 0..width as i64 {
            let mut any = false;
            let mut all = true;
            for dy in -r..=r {
                for dx in -r..=r {
                    let (yy, xx) = (y + dy, x + dx);
                    let inside = yy >= 0 && xx >= 0 && yy < height as i64 && xx < width as i64;
                    let value = inside && mask[(yy as usize) * width + xx as usize];
                    any |= value;
                    all &= value;
                }
            }
            out[(y as usize) * width + x as usize] = if grow { any } else { all };
        }
    }
    out
}

/// The detections of a test image: the ground-truth masks with score 1, or perturbed ones
/// with `noise` (jittered masks, misses, swapped classes, a false detection, by score).
pub(crate) fn detections<R: Rng + ?Sized>(
    visible: &[&Visible],
    frame: &Rendered,
    noise: bool,
    rng: &mut R,
) -> Vec<DetectedObject> {
    let (w, h) = (frame.width, frame.height);
    let mut detections: Vec<DetectedObject> = Vec::new();
    for v in visible {
        let mask: Vec<bool> = frame
            .object
            .iter()
            .map(|&o| o as usize == v.index)
            .collect();
        if !noise {
            detections.push(DetectedObject {
                class_id: i32::from(v.class_id),
                score: 1.0,
                mask,
            });
            continue;
        }
        if rng.random::<f64>() < 0.1 {
            continue;
        }
        let radius = rng.random_range(-2..=2);
        let mask = if radius == 0 {
            mask
        } else {
            morph(&mask, w, h, radius)
        };
        let class_id = if rng.random::<f64>() < 0.03 {
            rng.random_range(1..=6)
        } else {
            i32::from(v.class_id)
        };
        let score = rng.random_range(0.7..1.0);
        detections.push(DetectedObject {
            class_id,
            score,
            mask,
        });
    }
    if noise && rng.random::<f64>() < 0.3 {
        let (cy, cx) = (
            rng.random_range(0.2..0.8) * h as f64,
            rng.random_range(0.2..0.8) * w as f64,
        );
        let (ry, rx) = (rng.random_range(10.0..50.0), rng.random_range(10.0..50.0));
        let mask = (0..w * h)
            .map(|i| {
                let (y, x) = ((i / w) as f64, (i % w) as f64);
                ((y - cy) / ry).powi(2) + ((x - cx) / rx).powi(2) <= 1.0
            })
            .collect();
        let class_id = rng.random_range(1..=6);
        let score = rng.random_range(0.3..0.7);
        detections.push(DetectedObject {
            class_id,
            score,
            mask,
        });
    }
    if noise {
        detections.sort_by(|a, b| b.score.total_cmp(&a.score));
    }
    detections
}
