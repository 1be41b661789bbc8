//! Triangle meshes with a part label per triangle, and the builders the category generators use.

use std::f64::consts::TAU;

use dualpose_geometry::nalgebra::{Matrix3, Vector3};

/// What a triangle belongs to; it picks the material and marks mug handles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// The main surface.
    Body,
    /// A printed label band (bottles, cans) or a keyboard deck.
    Label,
    /// A dark detail: lens, screen, caps.
    Detail,
    /// A mug handle (its visibility is labelled).
    Handle,
}

/// A triangle mesh.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<Vector3<f64>>,
    /// Triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
    /// The part of each triangle.
    pub parts: Vec<Part>,
}

impl Mesh {
    /// Appends `other`.
    pub fn append(&mut self, other: Mesh) {
        let offset = self.vertices.len() as u32;
        self.vertices.extend(other.vertices);
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + offset, t[1] + offset, t[2] + offset]),
        );
        self.parts.extend(other.parts);
    }

    /// Applies `x -> rotation * x + translation` to every vertex.
    pub fn transform(mut self, rotation: &Matrix3<f64>, translation: &Vector3<f64>) -> Self {
        for v in &mut self.vertices {
            *v = rotation * *v + translation;
        }
        self
    }

    /// The axis-aligned bounding box `(min, max)`; zeros for an empty mesh.
    pub fn bounds(&self) -> (Vector3<f64>, Vector3<f64>) {
        let mut it = self.vertices.iter();
        let Some(first) = it.next() else {
            return (Vector3::zeros(), Vector3::zeros());
        };
        it.fold((*first, *first), |(lo, hi), v| (lo.inf(v), hi.sup(v)))
    }

    /// NOCS normalisation: the tight box centred at the origin with a unit diagonal.
    pub fn normalised(mut self) -> Self {
        let (lo, hi) = self.bounds();
        let centre = (lo + hi) / 2.0;
        let diagonal = (hi - lo).norm();
        let scale = if diagonal > 0.0 { 1.0 / diagonal } else { 1.0 };
        for v in &mut self.vertices {
            *v = (*v - centre) * scale;
        }
        self
    }

    /// Tight-box extents.
    pub fn extents(&self) -> Vector3<f64> {
        let (lo, hi) = self.bounds();
        hi - lo
    }

    /// Wavefront OBJ text; with `flip_z` the z coordinate is negated (the CAMERA model files).
    pub fn to_obj(&self, flip_z: bool) -> String {
        let mut out = String::with_capacity(self.vertices.len() * 40 + self.triangles.len() * 24);
        for v in &self.vertices {
            let z = if flip_z { -v.z } else { v.z };
            out.push_str(&format!("v {:.6} {:.6} {:.6}\n", v.x, v.y, z));
        }
        for t in &self.triangles {
            out.push_str(&format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1));
        }
        out
    }
}

/// A surface of revolution about the y axis through the profile `(radius, y)`, with `segments`
/// around; `part_of(k)` gives the part of the band between profile points `k` and `k + 1`.
/// Profile points with radius 0 close the surface.
pub fn revolve(profile: &[(f64, f64)], segments: usize, part_of: impl Fn(usize) -> Part) -> Mesh {
    let mut mesh = Mesh::default();
    let segments = segments.max(3);
    for &(r, y) in profile {
        for k in 0..segments {
            let a = TAU * k as f64 / segments as f64;
            mesh.vertices
                .push(Vector3::new(r * a.cos(), y, -r * a.sin()));
        }
    }
    for ring in 0..profile.len().saturating_sub(1) {
        let part = part_of(ring);
        let base = (ring * segments) as u32;
        let next = base + segments as u32;
        for k in 0..segments as u32 {
            let k1 = (k + 1) % segments as u32;
            if profile[ring].0 > 0.0 {
                mesh.triangles.push([base + k, base + k1, next + k1]);
                mesh.parts.push(part);
            }
            if profile[ring + 1].0 > 0.0 {
                mesh.triangles.push([base + k, next + k1, next + k]);
                mesh.parts.push(part);
            }
        }
    }
    mesh
}

/// An axis-aligned box with the given half sizes, centred at the origin.
pub fn cuboid(half: Vector3<f64>, part: Part) -> Mesh {
    let mut mesh = Mesh::default();
    for i in 0..8 {
        mesh.vertices.push(Vector3::new(
            if i & 1 == 0 { -half.x } else { half.x },
            if i & 2 == 0 { -half.y } else { half.y },
            if i & 4 == 0 { -half.z } else { half.z },
        ));
    }
    const FACES: [[u32; 4]; 6] = [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ];
    for f in FACES {
        mesh.triangles.push([f[0], f[1], f[2]]);
        mesh.triangles.push([f[0], f[2], f[3]]);
        mesh.parts.extend([part, part]);
    }
    mesh
}

/// A closed cylinder along y from `y0` to `y1`.
pub fn cylinder(radius: f64, y0: f64, y1: f64, segments: usize, part: Part) -> Mesh {
    revolve(
        &[(0.0, y0), (radius, y0), (radius, y1), (0.0, y1)],
        segments,
        |_| part,
    )
}

/// A UV sphere-like ellipsoid with the given semi-axes.
pub fn ellipsoid(semi: Vector3<f64>, rings: usize, segments: usize, part: Part) -> Mesh {
    let rings = rings.max(3);
    let profile: Vec<(f64, f64)> = (0..=rings)
        .map(|i| {
            let t = std::f64::consts::PI * i as f64 / rings as f64;
            (t.sin().max(0.0), -t.cos())
        })
        .collect();
    let mut mesh = revolve(&profile, segments, |_| part);
    for v in &mut mesh.vertices {
        v.x *= semi.x;
        v.y *= semi.y;
        v.z *= semi.z;
    }
    mesh
}

/// A tube of radius `radius` swept along the polyline `path`, with `sides` around.
pub fn tube(path: &[Vector3<f64>], radius: f64, sides: usize, part: Part) -> Mesh {
    let mut mesh = Mesh::default();
    let n = path.len();
    if n < 2 {
        return mesh;
    }
    let sides = sides.max(3);
    for i in 0..n {
        let tangent = if i == 0 {
            path[1] - path[0]
        } else if i == n - 1 {
            path[n - 1] - path[n - 2]
        } else {
            path[i + 1] - path[i - 1]
        }
        .normalize();
        let helper = if tangent.z.abs() < 0.9 {
            Vector3::z()
        } else {
            Vector3::x()
        };
        let u = tangent.cross(&helper).normalize();
        let w = tangent.cross(&u);
        for k in 0..sides {
            let a = TAU * k as f64 / sides as f64;
            mesh.vertices
                .push(path[i] + radius * (a.cos() * u + a.sin() * w));
        }
    }
    for i in 0..n - 1 {
        let base = (i * sides) as u32;
        let next = base + sides as u32;
        for k in 0..sides as u32 {
            let k1 = (k + 1) % sides as u32;
            mesh.triangles.push([base + k, base + k1, next + k1]);
            mesh.triangles.push([base + k, next + k1, next + k]);
            mesh.parts.extend([part, part]);
        }
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalisation_gives_a_centred_unit_diagonal_box() {
        let mesh = cuboid(Vector3::new(1.0, 2.0, 3.0), Part::Body)
            .transform(&Matrix3::identity(), &Vector3::new(5.0, -1.0, 2.0))
            .normalised();
        let (lo, hi) = mesh.bounds();
        assert!((lo + hi).norm() < 1e-12);
        assert!(((hi - lo).norm() - 1.0).abs() < 1e-12);
        assert_eq!(mesh.triangles.len(), 12);
    }

    #[test]
    fn revolved_cylinder_is_closed_and_labelled() {
        let mesh = cylinder(0.5, 0.0, 2.0, 16, Part::Detail);
        // Bottom cap, side (two triangles per segment) and top cap.
        assert_eq!(mesh.triangles.len(), 16 * 4);
        assert!(mesh.parts.iter().all(|p| *p == Part::Detail));
        let obj = mesh.to_obj(true);
        assert!(obj.lines().filter(|l| l.starts_with("f ")).count() == 64);
    }
}
