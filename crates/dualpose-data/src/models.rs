//! The object models of an instance-level cache (`models.json` beside its manifest): for each
//! class id in it, a fixed sample of the model's points and the rotational symmetry found in
//! the model. The second stage's loss reads the points (DenseFusion's ADD / ADD-S over model
//! points); the preparation canonicalises the rotation targets of symmetric objects by the
//! symmetry.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dualpose_geometry::nalgebra::Vector3;
use dualpose_geometry::symmetry::{Symmetry, find_symmetry};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::DataError;

/// The file beside a cache's manifest.
pub const MODELS_FILE: &str = "models.json";

/// Points kept per model (DenseFusion trains on 500 model points).
pub const MODEL_POINTS: usize = 500;

/// One model of a cache.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheModel {
    /// The dataset's name of the object.
    pub name: String,
    /// Its rotational symmetry (only looked for in the dataset's symmetric objects).
    pub symmetry: Symmetry,
    /// [`MODEL_POINTS`] model points: object frame, relative to the box centre, metres.
    pub points: Vec<[f32; 3]>,
    /// Every model point (at most [`POOL_POINTS`], a seeded sample of larger models), in the
    /// same frame: what a loss drawing its points anew for every item samples from
    /// (DenseFusion's 2,600 on YCB-Video). Empty in caches prepared before it existed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pool: Vec<[f32; 3]>,
}

/// The most model points a cache keeps for drawing anew ([`CacheModel::pool`]).
pub const POOL_POINTS: usize = 10_000;

impl CacheModel {
    /// The model of `points` (object frame, metres) whose box centre is `centre`: a sample of
    /// [`MODEL_POINTS`] of them drawn with `seed` (all of them, repeated in turn, when there are
    /// fewer), and, when the dataset calls the object symmetric, the symmetry found in them.
    pub fn new(
        name: &str,
        points: &[Vector3<f64>],
        centre: &Vector3<f64>,
        symmetric: bool,
        seed: u64,
    ) -> Self {
        let chosen: Vec<usize> = if points.len() >= MODEL_POINTS {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut picked =
                rand::seq::index::sample(&mut rng, points.len(), MODEL_POINTS).into_vec();
            picked.sort_unstable();
            picked
        } else {
            (0..MODEL_POINTS).map(|k| k % points.len().max(1)).collect()
        };
        let relative = |p: &Vector3<f64>| {
            let q = p - centre;
            [q.x as f32, q.y as f32, q.z as f32]
        };
        let sample = chosen
            .into_iter()
            .filter_map(|k| points.get(k))
            .map(relative)
            .collect();
        let pool = if points.len() > POOL_POINTS {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x706f_6f6c);
            let mut picked =
                rand::seq::index::sample(&mut rng, points.len(), POOL_POINTS).into_vec();
            picked.sort_unstable();
            picked.into_iter().map(|k| relative(&points[k])).collect()
        } else {
            points.iter().map(relative).collect()
        };
        Self {
            name: name.to_string(),
            symmetry: match symmetric {
                true => find_symmetry(points),
                false => Symmetry::None,
            },
            points: sample,
            pool,
        }
    }
}

/// The models of a cache, by class id (YCB-Video class index, LineMOD object id).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CacheModels {
    /// The models.
    pub models: BTreeMap<u8, CacheModel>,
}

/// The models file of the cache folder `dir`.
pub fn models_path(dir: &Path) -> PathBuf {
    dir.join(MODELS_FILE)
}

/// Writes the models of the cache `dir` atomically (removing an older file when there are
/// none, as for NOCS sources).
pub fn write_models(dir: &Path, models: &CacheModels) -> Result<(), DataError> {
    let path = models_path(dir);
    if models.models.is_empty() {
        return match std::fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(DataError::io(&path, e)),
            _ => Ok(()),
        };
    }
    let text =
        serde_json::to_string(models).map_err(|e| DataError::format(&path, e.to_string()))?;
    dualpose_io::write_atomically(&path, text.as_bytes()).map_err(|e| DataError::io(&path, e))
}

/// The models of the cache `dir` (none when it has no models file). Each model must hold
/// [`MODEL_POINTS`] finite points.
pub fn read_models(dir: &Path) -> Result<CacheModels, DataError> {
    let path = models_path(dir);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(CacheModels::default()),
        Err(e) => return Err(DataError::io(&path, e)),
    };
    let models: CacheModels =
        serde_json::from_str(&text).map_err(|e| DataError::format(&path, e.to_string()))?;
    for (class, model) in &models.models {
        if model.points.len() != MODEL_POINTS
            || model
                .points
                .iter()
                .chain(&model.pool)
                .flatten()
                .any(|v| !v.is_finite())
        {
            return Err(DataError::format(
                &path,
                format!(
                    "class {class} ({}) has {} points, not {MODEL_POINTS} finite ones",
                    model.name,
                    model.points.len()
                ),
            ));
        }
    }
    Ok(models)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn models_round_trip_and_a_short_one_is_refused() {
        let dir = tempfile::tempdir().expect("temporary folder");
        let points: Vec<Vector3<f64>> = (0..800)
            .map(|k| {
                let a = k as f64 * 0.1;
                Vector3::new(0.1 + 0.05 * a.cos(), 0.05 * a.sin(), 0.001 * k as f64)
            })
            .collect();
        let model = CacheModel::new("bowl", &points, &Vector3::new(0.1, 0.0, 0.4), false, 3);
        assert_eq!(model.points.len(), MODEL_POINTS);
        assert!(model.points.iter().all(|p| p[0].abs() <= 0.05 + 1e-6));
        // The pool keeps every point, relative to the centre.
        assert_eq!(model.pool.len(), 800);
        assert!((model.pool[5][2] - (0.005 - 0.4) as f32).abs() < 1e-6);
        let mut models = CacheModels::default();
        models.models.insert(13, model.clone());
        write_models(dir.path(), &models).expect("write");
        assert_eq!(read_models(dir.path()).expect("read"), models);
        // A model with too few points names its class.
        models
            .models
            .get_mut(&13)
            .expect("model")
            .points
            .truncate(10);
        write_models(dir.path(), &models).expect("write");
        let error = read_models(dir.path()).expect_err("short").to_string();
        assert!(error.contains("class 13 (bowl)"), "{error}");
        // No models: the file goes, and reading gives none.
        write_models(dir.path(), &CacheModels::default()).expect("remove");
        assert!(!models_path(dir.path()).exists());
        assert!(read_models(dir.path()).expect("none").models.is_empty());
        // Fewer points than kept: repeated in turn.
        let few = CacheModel::new("tiny", &points[..7], &Vector3::zeros(), false, 0);
        assert_eq!(few.points.len(), MODEL_POINTS);
        assert_eq!(few.points[7], few.points[0]);
    }
}
