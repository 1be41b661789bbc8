//! NOCS object model files: the extents of a meta line's model (CAMERA `bbox.txt`, REAL
//! `<name>.txt`) and Wavefront OBJ meshes. Re-exported by [`crate::nocs`].

use std::path::{Path, PathBuf};

use dualpose_geometry::nalgebra::Vector3;

use super::ModelRef;
use crate::{DataError, read_text};

fn parse_floats(path: &Path, text: &str) -> Result<Vec<f64>, DataError> {
    text.split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| DataError::format(path, format!("`{t}` is not a finite number")))
        })
        .collect()
}

/// The candidate extents files of a meta line's model under `obj_models/`, in lookup order:
/// CAMERA `{train,val}/<synset>/<id>/bbox.txt`, REAL `{real_train,real_test}/<name>.txt`.
pub fn model_extents_files(models: &Path, model: &ModelRef) -> [PathBuf; 2] {
    match model {
        ModelRef::Camera { synset, model_id } => ["train", "val"].map(|split| {
            models
                .join(split)
                .join(synset)
                .join(model_id)
                .join("bbox.txt")
        }),
        ModelRef::Real { name } => {
            ["real_train", "real_test"].map(|split| models.join(split).join(format!("{name}.txt")))
        }
    }
}

/// The extents of a meta line's model from the first of [`model_extents_files`] that reads, as
/// CAMERA's `bbox.txt` or REAL's unit-diagonal extents: `Missing` naming the first candidate when
/// none exists, else the first candidate's error when none reads.
pub fn read_model_extents(
    models: &Path,
    model: &ModelRef,
) -> Result<(PathBuf, Vector3<f64>), DataError> {
    let candidates = model_extents_files(models, model);
    let mut first_error = None;
    for path in candidates.iter().filter(|p| p.is_file()) {
        let read = match model {
            ModelRef::Camera { .. } => read_bbox_extents(path),
            ModelRef::Real { .. } => read_real_extents(path),
        };
        match read {
            Ok(extents) => return Ok((path.clone(), extents)),
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    Err(first_error.unwrap_or_else(|| DataError::Missing {
        path: candidates[0].clone(),
    }))
}

/// CAMERA `bbox.txt` (2 x 3, row 0 the maximum, row 1 the minimum) as extents `row 0 - row 1`.
pub fn read_bbox_extents(path: &Path) -> Result<Vector3<f64>, DataError> {
    let values = parse_floats(path, &read_text(path)?)?;
    if values.len() != 6 {
        return Err(DataError::format(
            path,
            format!("{} numbers, expected 2 rows of 3", values.len()),
        ));
    }
    let extents = Vector3::new(
        values[0] - values[3],
        values[1] - values[4],
        values[2] - values[5],
    );
    if extents.iter().any(|e| *e <= 0.0) {
        return Err(DataError::format(
            path,
            format!("row 0 must be the maximum corner; extents {extents:?}"),
        ));
    }
    Ok(extents)
}

/// REAL `<name>.txt`: three extents, normalised to unit diagonal as NOCS does.
pub fn read_real_extents(path: &Path) -> Result<Vector3<f64>, DataError> {
    let values = parse_floats(path, &read_text(path)?)?;
    if values.len() != 3 || values.iter().any(|v| *v <= 0.0) {
        return Err(DataError::format(
            path,
            format!("expected 3 positive extents, found {values:?}"),
        ));
    }
    let v = Vector3::new(values[0], values[1], values[2]);
    Ok(v / v.norm())
}

/// A triangle mesh read from an OBJ file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ObjMesh {
    /// Vertex positions.
    pub vertices: Vec<[f64; 3]>,
    /// Triangles (0-based vertex indices); polygons are fan-triangulated.
    pub triangles: Vec<[u32; 3]>,
}

/// Reads the `v` and `f` records of an OBJ file (`f a/b/c ...` forms and negative indices
/// accepted). With `flip_z` the z coordinate is negated, as NOCS loads CAMERA models.
pub fn read_obj(path: &Path, flip_z: bool) -> Result<ObjMesh, DataError> {
    let text = read_text(path)?;
    let mut mesh = ObjMesh::default();
    for (index, line) in text.lines().enumerate() {
        let at = |m: String| DataError::format(path, format!("line {}: {m}", index + 1));
        let mut fields = line.split_whitespace();
        match fields.next() {
            Some("v") => {
                let v: Vec<f64> = fields
                    .take(3)
                    .map(|t| t.parse::<f64>().ok().filter(|x| x.is_finite()))
                    .collect::<Option<_>>()
                    .ok_or_else(|| at("a vertex needs 3 finite numbers".into()))?;
                if v.len() != 3 {
                    return Err(at("a vertex needs 3 numbers".into()));
                }
                mesh.vertices
                    .push([v[0], v[1], if flip_z { -v[2] } else { v[2] }]);
            }
            Some("f") => {
                let n = mesh.vertices.len() as i64;
                let corners: Vec<u32> = fields
                    .map(|t| {
                        let first = t.split('/').next().unwrap_or("");
                        let i: i64 = first
                            .parse()
                            .map_err(|_| at(format!("bad face index `{t}`")))?;
                        let resolved = if i < 0 { n + i } else { i - 1 };
                        if resolved < 0 || resolved >= n {
                            return Err(at(format!(
                                "face index {i} outside the {n} vertices so far"
                            )));
                        }
                        Ok(resolved as u32)
                    })
                    .collect::<Result<_, _>>()?;
                if corners.len() < 3 {
                    return Err(at("a face needs at least 3 vertices".into()));
                }
                for k in 1..corners.len() - 1 {
                    mesh.triangles
                        .push([corners[0], corners[k], corners[k + 1]]);
                }
            }
            _ => {}
        }
    }
    Ok(mesh)
}
