//! A CPU z-buffer renderer: every pixel centre's nearest surface, its depth, instance, NOCS
//! coordinate and a shaded colour.
//!
//! Depths are exact: a pixel's depth is where its ray meets the triangle's plane, so the
//! back-projected pixel is a point of the surface and its NOCS coordinate is that point mapped
//! through the inverse object pose.

use dualpose_geometry::camera::Intrinsics;
use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_geometry::similarity::Similarity;
use rand::Rng;

use crate::mesh::Part;
use crate::scene::{Appearance, Layout, Model, View};
use crate::shapes::ShapeClass;

/// Nearest allowed depth, metres; triangles closer than this are not drawn.
const NEAR: f64 = 0.05;
/// Marks a pixel that sees no object.
pub const NO_OBJECT: u16 = u16::MAX;

/// What each pixel of a rendered view sees.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Shaded colour, RGB 8-bit.
    pub color: Vec<u8>,
    /// Depth of the nearest surface in metres (objects and table), 0 where nothing is hit.
    pub depth: Vec<f64>,
    /// Index of the object seen (into the layout), [`NO_OBJECT`] for table or background.
    pub object: Vec<u16>,
    /// The part seen on objects.
    pub part: Vec<Part>,
    /// NOCS coordinate in [0, 1] on objects.
    pub nocs: Vec<[f64; 3]>,
}

#[derive(Clone, Copy, PartialEq)]
enum Hit {
    None,
    Table,
    Object { object: u16, triangle: u32 },
}

struct Target<'a> {
    width: usize,
    height: usize,
    intrinsics: &'a Intrinsics,
    depth: Vec<f64>,
    hit: Vec<Hit>,
}

impl Target<'_> {
    /// Draws one camera-frame triangle with a z test.
    fn triangle(&mut self, p: [Vector3<f64>; 3], hit: Hit) {
        if p.iter().any(|v| v.z < NEAR) {
            return;
        }
        let k = self.intrinsics;
        let s: Vec<(f64, f64)> = p
            .iter()
            .map(|v| (k.fx * v.x / v.z + k.cx, k.fy * v.y / v.z + k.cy))
            .collect();
        let edge = |a: (f64, f64), b: (f64, f64), c: (f64, f64)| {
            (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)
        };
        let area = edge(s[0], s[1], s[2]);
        if area.abs() < 1e-12 {
            return;
        }
        let min_u = s
            .iter()
            .map(|q| q.0)
            .fold(f64::INFINITY, f64::min)
            .ceil()
            .max(0.0);
        let max_u = s
            .iter()
            .map(|q| q.0)
            .fold(f64::NEG_INFINITY, f64::max)
            .floor()
            .min(self.width as f64 - 1.0);
        let min_v = s
            .iter()
            .map(|q| q.1)
            .fold(f64::INFINITY, f64::min)
            .ceil()
            .max(0.0);
        let max_v = s
            .iter()
            .map(|q| q.1)
            .fold(f64::NEG_INFINITY, f64::max)
            .floor()
            .min(self.height as f64 - 1.0);
        if min_u > max_u || min_v > max_v {
            return;
        }
        let inv_z = [1.0 / p[0].z, 1.0 / p[1].z, 1.0 / p[2].z];
        for v in min_v as usize..=max_v as usize {
            for u in min_u as usize..=max_u as usize {
                let q = (u as f64, v as f64);
                let w0 = edge(s[1], s[2], q) / area;
                let w1 = edge(s[2], s[0], q) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < -1e-9 || w1 < -1e-9 || w2 < -1e-9 {
                    continue;
                }
                let z = 1.0 / (w0 * inv_z[0] + w1 * inv_z[1] + w2 * inv_z[2]);
                let index = v * self.width + u;
                if z < self.depth[index] {
                    self.depth[index] = z;
                    self.hit[index] = hit;
                }
            }
        }
    }
}

/// Exact depth along the pixel ray to the plane of a triangle.
fn ray_plane_depth(k: &Intrinsics, u: f64, v: f64, p: &[Vector3<f64>; 3]) -> Option<f64> {
    let ray = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
    let normal = (p[1] - p[0]).cross(&(p[2] - p[0]));
    let denominator = normal.dot(&ray);
    (denominator.abs() > 1e-15).then(|| normal.dot(&p[0]) / denominator)
}

fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * t)
}

fn material(class: ShapeClass, part: Part, look: &Appearance, nocs: &[f64; 3]) -> [f64; 3] {
    match part {
        Part::Body | Part::Handle => look.body,
        Part::Detail => look.detail,
        Part::Label if class == ShapeClass::Laptop => {
            // A keyboard: rows of dark keys on the deck.
            let key = (nocs[0] * 28.0).fract() < 0.78 && (nocs[2] * 14.0).fract() < 0.7;
            if key {
                look.detail
            } else {
                mix(look.body, look.label, 0.3)
            }
        }
        Part::Label => {
            let around = (nocs[2] - 0.5).atan2(nocs[0] - 0.5);
            let band = ((nocs[1] * look.stripes).fract() < 0.5) as u8 as f64;
            let blocks = ((around * 3.0).sin() * (nocs[1] * 40.0).sin() > 0.3) as u8 as f64;
            mix(
                mix(look.label, look.body, 0.35 * band),
                look.detail,
                0.5 * blocks,
            )
        }
    }
}

/// Renders `view` of `layout`: objects with their part materials under one directional light and
/// an ambient term, the table as planks, a wall behind, and Gaussian sensor noise of
/// `colour_noise` (0..255 units) on the colour image.
pub fn render<R: Rng + ?Sized>(
    library: &[Model],
    layout: &Layout,
    view: &View,
    intrinsics: &Intrinsics,
    (width, height): (usize, usize),
    colour_noise: f64,
    rng: &mut R,
) -> Rendered {
    let mut target = Target {
        width,
        height,
        intrinsics,
        depth: vec![f64::INFINITY; width * height],
        hit: vec![Hit::None; width * height],
    };
    // Objects, transformed once into the camera frame.
    let posed: Vec<Vec<Vector3<f64>>> = layout
        .objects
        .iter()
        .map(|o| {
            let pose = view.object_pose(o);
            library[o.model]
                .mesh
                .vertices
                .iter()
                .map(|v| pose.apply(v))
                .collect()
        })
        .collect();
    draw_objects(&mut target, library, layout, &posed);
    draw_table(&mut target, view);
    let scene = Shading {
        library,
        layout,
        view,
        intrinsics,
        posed: &posed,
        inverse: layout
            .objects
            .iter()
            .map(|o| view.object_pose(o).inverse())
            .collect(),
        world_from_camera: view.rotation.transpose(),
        table_normal: view.rotation * Vector3::y(),
    };
    let mut out = Rendered {
        width,
        height,
        color: vec![0u8; width * height * 3],
        depth: vec![0.0; width * height],
        object: vec![NO_OBJECT; width * height],
        part: vec![Part::Body; width * height],
        nocs: vec![[0.0; 3]; width * height],
    };
    for index in 0..width * height {
        let rgb = scene.pixel(&target, index, &mut out);
        for (value, channel) in out.color[3 * index..3 * index + 3].iter_mut().zip(rgb) {
            let noise = if colour_noise > 0.0 {
                colour_noise * gaussian(rng)
            } else {
                0.0
            };
            *value = (channel * 255.0 + noise).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// Rasterises every object's triangles (`posed`: their vertices in the camera frame).
fn draw_objects(
    target: &mut Target,
    library: &[Model],
    layout: &Layout,
    posed: &[Vec<Vector3<f64>>],
) {
    for (index, o) in layout.objects.iter().enumerate() {
        let vertices = &posed[index];
        for (t, tri) in library[o.model].mesh.triangles.iter().enumerate() {
            let p = tri.map(|i| vertices[i as usize]);
            target.triangle(
                p,
                Hit::Object {
                    object: index as u16,
                    triangle: t as u32,
                },
            );
        }
    }
}

/// Rasterises the table: a 4 m square of 10 cm tiles around the scene.
fn draw_table(target: &mut Target, view: &View) {
    let tile = 0.1;
    let half = 20;
    for i in -half..half {
        for j in -half..half {
            let corner = |a: i32, b: i32| {
                view.to_camera(&Vector3::new(f64::from(a) * tile, 0.0, f64::from(b) * tile))
            };
            let (a, b, c, d) = (
                corner(i, j),
                corner(i + 1, j),
                corner(i + 1, j + 1),
                corner(i, j + 1),
            );
            target.triangle([a, b, c], Hit::Table);
            target.triangle([a, c, d], Hit::Table);
        }
    }
}

/// What the shading of a rasterised frame needs.
struct Shading<'a> {
    library: &'a [Model],
    layout: &'a Layout,
    view: &'a View,
    intrinsics: &'a Intrinsics,
    /// The objects' vertices in the camera frame.
    posed: &'a [Vec<Vector3<f64>>],
    /// Camera to object (model) frame, per object.
    inverse: Vec<Similarity>,
    /// The camera frame's axes in the world frame (the view's rotation, transposed).
    world_from_camera: Matrix3<f64>,
    /// The table's normal in the camera frame.
    table_normal: Vector3<f64>,
}

impl Shading<'_> {
    /// Diffuse and specular shading of `base` at `point` (camera frame) with `normal`.
    fn shade(
        &self,
        base: [f64; 3],
        normal: Vector3<f64>,
        point: &Vector3<f64>,
        gloss: f64,
    ) -> [f64; 3] {
        let light = self.view.light;
        let eye = -point.normalize();
        let n = if normal.dot(&eye) < 0.0 {
            -normal
        } else {
            normal
        };
        let diffuse = n.dot(&light).max(0.0);
        let half_vector = (light + eye).normalize();
        let specular = gloss * n.dot(&half_vector).max(0.0).powi(24);
        base.map(|c| 0.3 * c + 0.75 * c * diffuse + specular)
    }

    /// The colour of pixel `index`, writing its depth, object, part and coordinate into `out`.
    fn pixel(&self, target: &Target, index: usize, out: &mut Rendered) -> [f64; 3] {
        let (width, height) = (out.width, out.height);
        let (v, u) = ((index / width) as f64, (index % width) as f64);
        match target.hit[index] {
            Hit::None => {
                let t = v / height as f64;
                mix(self.layout.wall, self.layout.wall.map(|c| c * 0.6), t)
            }
            Hit::Table => {
                let z = target.depth[index];
                out.depth[index] = z;
                let p = self.intrinsics.backproject(u, v, z);
                let w = self.world_from_camera * p + self.view.position;
                let (a, b, plank) = self.layout.table;
                let stripe = ((w.x / plank).floor() as i64).rem_euclid(2) as f64;
                let grain = 0.5 + 0.5 * (w.z * 60.0 + 3.0 * (w.x * 7.0).sin()).sin();
                let base = mix(mix(a, b, stripe), a, 0.25 * grain);
                self.shade(base, self.table_normal, &p, 0.1)
            }
            Hit::Object {
                object: o,
                triangle,
            } => {
                let placement = &self.layout.objects[o as usize];
                let model = &self.library[placement.model];
                let tri = model.mesh.triangles[triangle as usize];
                let vertices = &self.posed[o as usize];
                let p3 = tri.map(|i| vertices[i as usize]);
                let z = ray_plane_depth(self.intrinsics, u, v, &p3).unwrap_or(target.depth[index]);
                out.depth[index] = z;
                let p = self.intrinsics.backproject(u, v, z);
                let m = self.inverse[o as usize].apply(&p);
                let coordinate = [m.x + 0.5, m.y + 0.5, m.z + 0.5];
                out.object[index] = o;
                let surface = model.mesh.parts[triangle as usize];
                out.part[index] = surface;
                out.nocs[index] = coordinate;
                let normal = (p3[1] - p3[0]).cross(&(p3[2] - p3[0])).normalize();
                let look = &placement.appearance;
                self.shade(
                    material(model.class, surface, look, &coordinate),
                    normal,
                    &p,
                    look.gloss,
                )
            }
        }
    }
}

/// A standard normal sample (Box-Muller).
pub fn gaussian<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
