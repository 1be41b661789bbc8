//! Procedural meshes of the six NOCS categories and of distractors, NOCS-normalised (tight box
//! centred, unit diagonal, y up). Orientation conventions shared by every instance of a class:
//! revolved classes are symmetric about y; mug handles point to +x; camera lenses and laptop
//! keyboards face +z, with the laptop hinge at the back (-z).

use std::f64::consts::PI;

use dualpose_geometry::nalgebra::{Matrix3, Vector3};
use dualpose_geometry::rotation::rot_x;
use rand::Rng;

use crate::mesh::{Mesh, Part, cuboid, cylinder, ellipsoid, revolve, tube};

/// The object classes the generator makes (NOCS ids; 0 = distractor).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ShapeClass {
    /// Distractor (class 0).
    Distractor,
    /// Bottle (1).
    Bottle,
    /// Bowl (2).
    Bowl,
    /// Camera (3).
    Camera,
    /// Can (4).
    Can,
    /// Laptop (5).
    Laptop,
    /// Mug (6).
    Mug,
}

impl ShapeClass {
    /// The six evaluated classes, in id order.
    pub const OBJECTS: [Self; 6] = [
        Self::Bottle,
        Self::Bowl,
        Self::Camera,
        Self::Can,
        Self::Laptop,
        Self::Mug,
    ];

    /// NOCS class id.
    pub fn id(self) -> u8 {
        match self {
            Self::Distractor => 0,
            Self::Bottle => 1,
            Self::Bowl => 2,
            Self::Camera => 3,
            Self::Can => 4,
            Self::Laptop => 5,
            Self::Mug => 6,
        }
    }

    /// Realistic range of the metric box diagonal, metres.
    pub fn diagonal_range(self) -> (f64, f64) {
        match self {
            Self::Distractor => (0.08, 0.22),
            Self::Bottle => (0.20, 0.34),
            Self::Bowl => (0.14, 0.24),
            Self::Camera => (0.12, 0.20),
            Self::Can => (0.12, 0.20),
            Self::Laptop => (0.36, 0.55),
            Self::Mug => (0.12, 0.18),
        }
    }
}

const SEGMENTS: usize = 40;

/// A new random instance of `class`, NOCS-normalised.
pub fn generate<R: Rng + ?Sized>(class: ShapeClass, rng: &mut R) -> Mesh {
    let mesh = match class {
        ShapeClass::Bottle => bottle(rng),
        ShapeClass::Bowl => bowl(rng),
        ShapeClass::Camera => camera(rng),
        ShapeClass::Can => can(rng),
        ShapeClass::Laptop => laptop(rng),
        ShapeClass::Mug => mug(rng),
        ShapeClass::Distractor => distractor(rng),
    };
    mesh.normalised()
}

fn bottle<R: Rng + ?Sized>(rng: &mut R) -> Mesh {
    let body_r = rng.random_range(0.28..0.45);
    let body_h = rng.random_range(0.9..1.5);
    let shoulder_h = rng.random_range(0.15..0.45);
    let neck_r = body_r * rng.random_range(0.25..0.45);
    let neck_h = rng.random_range(0.15..0.45);
    let lip = neck_r * 1.18;
    let top = body_h + shoulder_h + neck_h;
    let label_lo = body_h * rng.random_range(0.2..0.35);
    let label_hi = body_h * rng.random_range(0.6..0.9);
    let mut profile = vec![
        (0.0, 0.0),
        (body_r * 0.92, 0.0),
        (body_r, 0.04),
        (body_r, label_lo),
        (body_r, label_hi),
        (body_r, body_h),
    ];
    for k in 1..=6 {
        let t = k as f64 / 6.0;
        let r = neck_r + (body_r - neck_r) * (0.5 + 0.5 * (PI * t).cos());
        profile.push((r, body_h + shoulder_h * t));
    }
    profile.extend([
        (neck_r, top - 0.06),
        (lip, top - 0.05),
        (lip, top),
        (0.0, top),
    ]);
    let cap_from = profile.len() - 4;
    revolve(&profile, SEGMENTS, |k| {
        if k >= cap_from {
            Part::Detail
        } else if k == 3 {
            Part::Label
        } else {
            Part::Body
        }
    })
}

fn bowl<R: Rng + ?Sized>(rng: &mut R) -> Mesh {
    let radius = 1.0;
    let height = rng.random_range(0.35..0.6);
    let foot = rng.random_range(0.3..0.5);
    let wall = rng.random_range(0.03..0.06);
    let flare = rng.random_range(0.6..1.4);
    let steps = 10;
    let mut outer = vec![(0.0, 0.0), (foot, 0.0)];
    for k in 1..=steps {
        let t = k as f64 / steps as f64;
        let r = foot + (radius - foot) * t.powf(1.0 / (1.0 + flare));
        outer.push((r, height * t));
    }
    let mut profile = outer.clone();
    profile.push((radius - wall, height));
    for &(r, y) in outer.iter().rev().skip(1) {
        if r == 0.0 {
            profile.push((0.0, y + wall));
        } else {
            profile.push(((r - wall).max(0.0), (y + wall).min(height - 0.5 * wall)));
        }
    }
    revolve(&profile, SEGMENTS, |_| Part::Body)
}

fn can<R: Rng + ?Sized>(rng: &mut R) -> Mesh {
    let r = rng.random_range(0.3..0.55);
    let h = rng.random_range(0.8..1.5);
    let rim = r * 0.93;
    let profile = [
        (0.0, 0.0),
        (rim, 0.0),
        (r, 0.05),
        (r, 0.12 * h),
        (r, 0.88 * h),
        (r, h - 0.05),
        (rim, h),
        (0.0, h),
    ];
    revolve(&profile, SEGMENTS, |k| match k {
        3 => Part::Label,
        0 | 6 => Part::Detail,
        _ => Part::Body,
    })
}

fn mug<R: Rng + ?Sized>(rng: &mut R) -> Mesh {
    let r = rng.random_range(0.35..0.5);
    let h = rng.random_range(0.8..1.2);
    let wall = rng.random_range(0.03..0.05);
    let taper = rng.random_range(0.85..1.0);
    let profile = [
        (0.0, 0.0),
        (r * taper, 0.0),
        (r, h),
        (r - wall, h),
        ((r - wall) * taper, wall),
        (0.0, wall),
    ];
    let mut mesh = revolve(&profile, SEGMENTS, |_| Part::Body);
    let handle_h = h * rng.random_range(0.45..0.7);
    let handle_w = r * rng.random_range(0.45..0.75);
    let tube_r = rng.random_range(0.035..0.06);
    let centre = h * rng.random_range(0.45..0.55);
    let path: Vec<Vector3<f64>> = (0..=16)
        .map(|k| {
            let t = PI * k as f64 / 16.0;
            Vector3::new(
                r - 0.5 * wall + handle_w * t.sin(),
                centre + 0.5 * handle_h * t.cos(),
                0.0,
            )
        })
        .collect();
    mesh.append(tube(&path, tube_r, 10, Part::Handle));
    mesh
}

fn laptop<R: Rng + ?Sized>(rng: &mut R) -> Mesh {
    let width = rng.random_range(1.2..1.6);
    let depth = rng.random_range(0.85..1.05);
    let base_t = rng.random_range(0.03..0.06);
    let screen_t = rng.random_range(0.02..0.04);
    let opening = rng.random_range(95.0f64..135.0).to_radians();
    let mut mesh = cuboid(
        Vector3::new(width / 2.0, base_t / 2.0, depth / 2.0),
        Part::Body,
    )
    .transform(&Matrix3::identity(), &Vector3::new(0.0, base_t / 2.0, 0.0));
    let deck = cuboid(Vector3::new(width * 0.42, 0.002, depth * 0.22), Part::Label).transform(
        &Matrix3::identity(),
        &Vector3::new(0.0, base_t + 0.002, -depth * 0.12),
    );
    mesh.append(deck);
    // The screen leaves the hinge (back edge, top of the base) along (0, sin a, cos a).
    let screen = cuboid(
        Vector3::new(width / 2.0, screen_t / 2.0, depth / 2.0),
        Part::Detail,
    )
    .transform(
        &Matrix3::identity(),
        &Vector3::new(0.0, screen_t / 2.0, depth / 2.0),
    );
    let hinge = Vector3::new(0.0, base_t, -depth / 2.0);
    mesh.append(screen.transform(&rot_x(-opening), &hinge));
    mesh
}

fn camera<R: Rng + ?Sized>(rng: &mut R) -> Mesh {
    let w = rng.random_range(1.0..1.4);
    let h = rng.random_range(0.6..0.85);
    let d = rng.random_range(0.35..0.6);
    let mut mesh = cuboid(Vector3::new(w / 2.0, h / 2.0, d / 2.0), Part::Body)
        .transform(&Matrix3::identity(), &Vector3::new(0.0, h / 2.0, 0.0));
    let lens_r = h * rng.random_range(0.28..0.4);
    let lens_len = d * rng.random_range(0.5..1.3);
    let lens_x = w * rng.random_range(-0.12..0.12);
    // A cylinder along y turned to point along +z from the front face.
    let lens = cylinder(lens_r, 0.0, lens_len, SEGMENTS, Part::Detail)
        .transform(&rot_x(PI / 2.0), &Vector3::new(lens_x, h * 0.48, d / 2.0));
    mesh.append(lens);
    let finder = cuboid(Vector3::new(w * 0.14, h * 0.1, d * 0.3), Part::Detail)
        .transform(&Matrix3::identity(), &Vector3::new(-w * 0.1, h * 1.1, 0.0));
    mesh.append(finder);
    let button = cylinder(h * 0.07, h, h * 1.08, 12, Part::Detail)
        .transform(&Matrix3::identity(), &Vector3::new(w * 0.32, 0.0, d * 0.1));
    mesh.append(button);
    mesh
}

fn distractor<R: Rng + ?Sized>(rng: &mut R) -> Mesh {
    let semi = Vector3::new(
        rng.random_range(0.2..1.0),
        rng.random_range(0.2..1.0),
        rng.random_range(0.2..1.0),
    );
    match rng.random_range(0..3) {
        0 => cuboid(semi, Part::Body),
        1 => ellipsoid(semi, 12, 24, Part::Body),
        _ => cylinder(semi.x, 0.0, 2.0 * semi.y, 24, Part::Body),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn every_class_is_normalised_and_varies() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for class in ShapeClass::OBJECTS
            .into_iter()
            .chain([ShapeClass::Distractor])
        {
            let a = generate(class, &mut rng);
            let b = generate(class, &mut rng);
            let (lo, hi) = a.bounds();
            assert!((lo + hi).norm() < 1e-9, "{class:?} not centred");
            assert!(((hi - lo).norm() - 1.0).abs() < 1e-9, "{class:?} diagonal");
            assert_eq!(a.triangles.len(), a.parts.len());
            assert!(
                (a.extents() - b.extents()).norm() > 1e-3,
                "{class:?} instances should differ"
            );
        }
    }

    #[test]
    fn mug_handles_point_to_plus_x() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..5 {
            let mug = generate(ShapeClass::Mug, &mut rng);
            let handle_x: Vec<f64> = mug
                .triangles
                .iter()
                .zip(&mug.parts)
                .filter(|(_, p)| **p == Part::Handle)
                .map(|(t, _)| mug.vertices[t[0] as usize].x)
                .collect();
            let mean = handle_x.iter().sum::<f64>() / handle_x.len() as f64;
            assert!(mean > 0.1, "handle centre x {mean}");
        }
    }

    #[test]
    fn laptop_screen_stands_up_behind_the_base() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let laptop = generate(ShapeClass::Laptop, &mut rng);
        let screen: Vec<&Vector3<f64>> = laptop
            .triangles
            .iter()
            .zip(&laptop.parts)
            .filter(|(_, p)| **p == Part::Detail)
            .flat_map(|(t, _)| t.iter().map(|&i| &laptop.vertices[i as usize]))
            .collect();
        let top = screen.iter().map(|v| v.y).fold(f64::MIN, f64::max);
        let mean_z = screen.iter().map(|v| v.z).sum::<f64>() / screen.len() as f64;
        assert!(top > 0.2 && mean_z < 0.0, "top {top}, mean z {mean_z}");
    }
}
