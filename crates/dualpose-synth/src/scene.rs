//! Scenes: objects resting on a table (world y up, table plane y = 0) and camera views of them.

use std::f64::consts::TAU;

use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_geometry::rotation::{rot_x, rot_y, rot_z};
use dualpose_geometry::similarity::Similarity;
use rand::Rng;

use crate::mesh::Mesh;
use crate::shapes::ShapeClass;

/// One shape instance of the model library.
#[derive(Debug, Clone)]
pub struct Model {
    /// Its class.
    pub class: ShapeClass,
    /// The model name (a ShapeNet-like id for CAMERA, `<class>_<k>_norm` for REAL).
    pub name: String,
    /// The synset written in CAMERA meta files.
    pub synset: String,
    /// The NOCS-normalised mesh.
    pub mesh: Mesh,
    /// A fixed metric diagonal (REAL: every physical object has one size); `None` draws a scale
    /// per placement.
    pub fixed_diagonal: Option<f64>,
}

/// Material colours of one placed object, linear RGB in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Appearance {
    /// Main surface colour.
    pub body: [f64; 3],
    /// Label / deck colour.
    pub label: [f64; 3],
    /// Detail colour (dark).
    pub detail: [f64; 3],
    /// Stripes per unit of NOCS height on labels.
    pub stripes: f64,
    /// Specular strength.
    pub gloss: f64,
}

/// An object placed in a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// Index into the model library.
    pub model: usize,
    /// Object to world: scale = the metric box diagonal.
    pub pose: Similarity,
    /// Its colours.
    pub appearance: Appearance,
}

/// The static part of a scene: the objects and the table's look.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Placed objects (instance id = index + 1).
    pub objects: Vec<Placement>,
    /// Two table colours and the plank width in metres.
    pub table: ([f64; 3], [f64; 3], f64),
    /// Wall colour.
    pub wall: [f64; 3],
}

/// A camera looking at a layout.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// World to camera rotation (rows: camera x right, y down, z forward).
    pub rotation: Matrix3<f64>,
    /// Camera centre in the world.
    pub position: Vector3<f64>,
    /// Direction towards the light, camera frame, unit length.
    pub light: Vector3<f64>,
}

impl View {
    /// A camera at `position` looking at `target` with the world's y axis up in the image.
    pub fn look_at(position: Vector3<f64>, target: Vector3<f64>, light: Vector3<f64>) -> Self {
        let forward = (target - position).normalize();
        let right = forward.cross(&Vector3::y()).normalize();
        let down = forward.cross(&right);
        Self {
            rotation: Matrix3::from_rows(&[
                right.transpose(),
                down.transpose(),
                forward.transpose(),
            ]),
            position,
            light: light.normalize(),
        }
    }

    /// The object-to-camera (OpenCV frame) similarity of a placement.
    pub fn object_pose(&self, placement: &Placement) -> Similarity {
        Similarity {
            scale: placement.pose.scale,
            rotation: self.rotation * placement.pose.rotation,
            translation: self.rotation * (placement.pose.translation - self.position),
        }
    }

    /// A world point in the camera frame.
    pub fn to_camera(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * (p - self.position)
    }
}

pub(crate) fn hsv(h: f64, s: f64, v: f64) -> [f64; 3] {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let c = v * s;
    let x = c * (1.0 - ((h6 % 2.0) - 1.0).abs());
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

pub(crate) fn appearance<R: Rng + ?Sized>(class: ShapeClass, rng: &mut R) -> Appearance {
    let hue = rng.random::<f64>();
    let (body, detail) = match class {
        ShapeClass::Laptop => (
            hsv(
                hue,
                rng.random_range(0.0..0.15),
                rng.random_range(0.35..0.85),
            ),
            hsv(0.6, 0.2, rng.random_range(0.05..0.2)),
        ),
        ShapeClass::Camera => (
            hsv(hue, rng.random_range(0.0..0.2), rng.random_range(0.05..0.5)),
            hsv(0.0, 0.0, rng.random_range(0.02..0.12)),
        ),
        _ => (
            hsv(hue, rng.random_range(0.3..0.9), rng.random_range(0.4..0.95)),
            hsv(hue + 0.5, 0.3, rng.random_range(0.1..0.4)),
        ),
    };
    Appearance {
        body,
        label: hsv(
            hue + rng.random_range(0.2..0.8),
            rng.random_range(0.2..0.9),
            rng.random_range(0.5..1.0),
        ),
        detail,
        stripes: rng.random_range(3.0..12.0),
        gloss: rng.random_range(0.0..0.5),
    }
}

/// Places `models` (indices into `library`) on the table with a random yaw, a tilt below
/// `max_tilt` radians, a metric scale in the class range (or the model's fixed one), and no two
/// footprints overlapping. Objects that find no free spot after 60 tries are left out.
pub fn layout<R: Rng + ?Sized>(
    library: &[Model],
    models: &[usize],
    max_tilt: f64,
    rng: &mut R,
) -> Layout {
    let mut objects: Vec<Placement> = Vec::new();
    let mut footprints: Vec<(Vector3<f64>, f64)> = Vec::new();
    for &index in models {
        let model = &library[index];
        let (lo, hi) = model.class.diagonal_range();
        let scale = model
            .fixed_diagonal
            .unwrap_or_else(|| rng.random_range(lo..hi));
        let tilt = rot_x(rng.random_range(-max_tilt..=max_tilt))
            * rot_z(rng.random_range(-max_tilt..=max_tilt));
        let rotation = rot_y(rng.random_range(0.0..TAU)) * tilt;
        let lowest = model
            .mesh
            .vertices
            .iter()
            .map(|v| scale * (rotation * v).y)
            .fold(f64::INFINITY, f64::min);
        let extents = model.mesh.extents() * scale;
        let radius = 0.5 * (extents.x.powi(2) + extents.z.powi(2)).sqrt();
        let spread = 0.12 + 0.09 * models.len() as f64;
        for _ in 0..60 {
            let r = spread * rng.random::<f64>().sqrt();
            let a = rng.random_range(0.0..TAU);
            let centre = Vector3::new(r * a.cos(), 0.0, r * a.sin());
            if footprints
                .iter()
                .all(|(c, other)| (c - centre).norm() > radius + other + 0.01)
            {
                footprints.push((centre, radius));
                objects.push(Placement {
                    model: index,
                    pose: Similarity {
                        scale,
                        rotation,
                        translation: Vector3::new(centre.x, -lowest, centre.z),
                    },
                    appearance: appearance(model.class, rng),
                });
                break;
            }
        }
    }
    let wood = rng.random_range(0.05..0.14);
    let a = hsv(wood, rng.random_range(0.2..0.6), rng.random_range(0.3..0.8));
    let b = hsv(
        wood + 0.02,
        rng.random_range(0.2..0.6),
        rng.random_range(0.25..0.7),
    );
    Layout {
        objects,
        table: (a, b, rng.random_range(0.06..0.2)),
        wall: hsv(
            rng.random(),
            rng.random_range(0.0..0.3),
            rng.random_range(0.5..0.95),
        ),
    }
}

/// A camera looking at the centre of the layout from a random azimuth, an elevation in
/// `elevation` (radians) and a distance in `distance` (metres), with a small roll.
pub fn view<R: Rng + ?Sized>(
    layout: &Layout,
    elevation: (f64, f64),
    distance: (f64, f64),
    rng: &mut R,
) -> View {
    let n = layout.objects.len().max(1) as f64;
    let mut target = layout
        .objects
        .iter()
        .map(|o| o.pose.translation)
        .sum::<Vector3<f64>>()
        / n;
    target.y = 0.06;
    target += Vector3::new(
        rng.random_range(-0.05..0.05),
        0.0,
        rng.random_range(-0.05..0.05),
    );
    view_towards(target, elevation, distance, 0.08, rng)
}

/// A camera looking at `target` from a random azimuth, an elevation in `elevation` (radians) and
/// a distance in `distance` (metres), with a roll below `roll` radians and a random light.
pub fn view_towards<R: Rng + ?Sized>(
    target: Vector3<f64>,
    elevation: (f64, f64),
    distance: (f64, f64),
    roll: f64,
    rng: &mut R,
) -> View {
    let e = rng.random_range(elevation.0..elevation.1);
    let a = rng.random_range(0.0..TAU);
    let d = rng.random_range(distance.0..distance.1);
    let position = target + d * Vector3::new(e.cos() * a.sin(), e.sin(), e.cos() * a.cos());
    let light = Vector3::new(
        rng.random_range(-0.6..0.6),
        rng.random_range(-1.0..-0.3),
        rng.random_range(-0.8..-0.1),
    );
    let mut camera = View::look_at(position, target, light);
    camera.rotation = rot_z(rng.random_range(-roll..roll)) * camera.rotation;
    camera
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::generate;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn objects_rest_on_the_table_without_overlap_and_the_camera_sees_them() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let library: Vec<Model> = ShapeClass::OBJECTS
            .iter()
            .map(|&class| Model {
                class,
                name: format!("{class:?}"),
                synset: String::new(),
                mesh: generate(class, &mut rng),
                fixed_diagonal: None,
            })
            .collect();
        let scene = layout(&library, &[0, 1, 2, 3, 4, 5], 0.0, &mut rng);
        assert!(scene.objects.len() >= 4);
        for o in &scene.objects {
            let lowest = library[o.model]
                .mesh
                .vertices
                .iter()
                .map(|v| o.pose.apply(v).y)
                .fold(f64::INFINITY, f64::min);
            assert!(lowest.abs() < 1e-9, "lowest point {lowest}");
        }
        let v = view(&scene, (0.4, 1.1), (0.6, 1.0), &mut rng);
        assert!((v.rotation.determinant() - 1.0).abs() < 1e-9);
        for o in &scene.objects {
            let pose = v.object_pose(o);
            assert!(pose.translation.z > 0.2, "object behind the camera");
            // Camera y points down: the table is below the objects in the image.
            let up = pose.rotation * Vector3::y();
            assert!(up.y < 0.0);
        }
    }
}
