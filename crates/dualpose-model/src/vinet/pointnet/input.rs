//! The input of the translation-and-size network: the points, their features, and every
//! neighbourhood the network gathers by (farthest points, balls, three nearest neighbours),
//! computed on the host from the points alone (`dualpose_geometry::neighbourhood`) and carried
//! to the device as row indices over the batch.

use burn::prelude::*;
use dualpose_geometry::neighbourhood::{ball_query, farthest_points, three_nearest};

use super::TsNetConfig;
use crate::ModelError;

/// One ball size of one abstraction level.
#[derive(Debug, Clone)]
pub struct Grouping {
    /// Rows of the level below, `[B * P * S]` (instance-major, then centre, then neighbour).
    pub rows: Tensor<1, Int>,
    /// Each neighbour's position relative to its centre, `[B * P * S, 3]`.
    pub offsets: Tensor<2>,
    /// Neighbours per centre (S).
    pub samples: usize,
}

/// How one level's features reach the level below it.
#[derive(Debug, Clone)]
pub struct Propagation {
    /// The three nearest rows of the level above, `[B * N * 3]`.
    pub rows: Tensor<1, Int>,
    /// Their inverse-distance weights, `[B * N, 3, 1]`.
    pub weights: Tensor<3>,
}

/// A batch for the translation-and-size network, every instance with the same point count N.
#[derive(Debug, Clone)]
pub struct TsInput {
    /// The points, centred by their mean, metres, `[B, N, 3]`.
    pub points: Tensor<3>,
    /// Each point's features (the point, its colour in [0, 1]), `[B * N, 6]`.
    pub features: Tensor<2>,
    /// Each instance's category (0-based), `[B]`.
    pub classes: Tensor<1, Int>,
    /// Per abstraction level, its two ball groupings.
    pub groupings: Vec<[Grouping; 2]>,
    /// Per feature-propagation module (from the input level up).
    pub propagations: Vec<Propagation>,
    /// The heads' dropout masks in training (translation, size), `[B * N, head_hidden[1]]`:
    /// 0 for a dropped unit, `1 / (1 - p)` for a kept one; `None`: no dropout.
    pub dropout: Option<[Tensor<2>; 2]>,
}

/// The host side of one level: its centres per instance.
type Level = Vec<Vec<[f32; 3]>>;

impl TsInput {
    /// The input of instances `points[i]` (centred, metres) with `colours[i]` ([0, 1]) of
    /// category `classes[i]`, on `device`. Every instance needs the same number of points, at
    /// least the first level's centres.
    pub fn new(
        config: &TsNetConfig,
        points: &[Vec<[f32; 3]>],
        colours: &[Vec<[f32; 3]>],
        classes: &[usize],
        device: &Device,
    ) -> Result<Self, ModelError> {
        let b = points.len();
        let n = points.first().map_or(0, Vec::len);
        check_batch(config, points, colours, classes, n)?;
        let mut levels: Vec<Level> = vec![points.to_vec()];
        let mut groupings = Vec::with_capacity(config.centres.len());
        for (l, &count) in config.centres.iter().enumerate() {
            let below = &levels[l];
            let centres: Level = below
                .iter()
                .map(|p| {
                    farthest_points(p, count)
                        .into_iter()
                        .map(|k| p[k])
                        .collect()
                })
                .collect();
            groupings.push(std::array::from_fn(|s| {
                grouping(
                    below,
                    &centres,
                    config.radii[l][s],
                    config.samples[s],
                    device,
                )
            }));
            levels.push(centres);
        }
        let propagations = (0..config.centres.len())
            .map(|l| propagation(&levels[l], &levels[l + 1], device))
            .collect();
        let flat: Vec<f32> = points.iter().flatten().flatten().copied().collect();
        let features: Vec<f32> = points
            .iter()
            .zip(colours)
            .flat_map(|(p, c)| p.iter().zip(c).flat_map(|(p, c)| p.iter().chain(c)))
            .copied()
            .collect();
        let classes: Vec<i64> = classes.iter().map(|&c| c as i64).collect();
        Ok(Self {
            points: Tensor::from_data(TensorData::new(flat, [b, n, 3]), device),
            features: Tensor::from_data(TensorData::new(features, [b * n, 6]), device),
            classes: Tensor::from_data(TensorData::new(classes, [b]), device),
            groupings,
            propagations,
            dropout: None,
        })
    }

    /// The input with dropout masks drawn by `keep(row, unit, head)`, which says whether unit
    /// `unit` of row `row` (instance-major) is kept in head `head` (0 translation, 1 size), at
    /// the rate `config.dropout`. Drawn by the caller, so that the draws are its own (a training
    /// batch's seeded generator) and not the device's.
    pub fn with_dropout(
        mut self,
        config: &TsNetConfig,
        mut keep: impl FnMut(usize, usize, usize) -> bool,
    ) -> Self {
        if config.dropout <= 0.0 {
            return self;
        }
        let rows = self.features.dims()[0];
        let units = config.head_hidden[1];
        let scale = (1.0 / (1.0 - config.dropout)) as f32;
        let device = self.features.device();
        let masks = std::array::from_fn(|head| {
            let mut values = Vec::with_capacity(rows * units);
            for row in 0..rows {
                for unit in 0..units {
                    values.push(if keep(row, unit, head) { scale } else { 0.0 });
                }
            }
            Tensor::from_data(TensorData::new(values, [rows, units]), &device)
        });
        self.dropout = Some(masks);
        self
    }

    /// Instances in the batch.
    pub fn len(&self) -> usize {
        self.points.dims()[0]
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The same batch on `device`.
    pub fn to_device(self, device: &Device) -> Self {
        let grouping = |g: Grouping| Grouping {
            rows: g.rows.to_device(device),
            offsets: g.offsets.to_device(device),
            samples: g.samples,
        };
        Self {
            points: self.points.to_device(device),
            features: self.features.to_device(device),
            classes: self.classes.to_device(device),
            groupings: self
                .groupings
                .into_iter()
                .map(|g| g.map(grouping))
                .collect(),
            propagations: self
                .propagations
                .into_iter()
                .map(|p| Propagation {
                    rows: p.rows.to_device(device),
                    weights: p.weights.to_device(device),
                })
                .collect(),
            dropout: self.dropout.map(|m| m.map(|t| t.to_device(device))),
        }
    }
}

fn check_batch(
    config: &TsNetConfig,
    points: &[Vec<[f32; 3]>],
    colours: &[Vec<[f32; 3]>],
    classes: &[usize],
    n: usize,
) -> Result<(), ModelError> {
    if points.is_empty() {
        return Err(ModelError::Shape("an empty batch".into()));
    }
    if colours.len() != points.len() || classes.len() != points.len() {
        return Err(ModelError::Shape(format!(
            "{} point sets, {} colour sets, {} classes",
            points.len(),
            colours.len(),
            classes.len()
        )));
    }
    for (i, (p, c)) in points.iter().zip(colours).enumerate() {
        if p.len() != n || c.len() != n {
            return Err(ModelError::Shape(format!(
                "instance {i} has {} points and {} colours, instance 0 has {n} points",
                p.len(),
                c.len()
            )));
        }
    }
    if n < config.centres[0] {
        return Err(ModelError::Shape(format!(
            "{n} points per instance, fewer than the first level's {} centres",
            config.centres[0]
        )));
    }
    if let Some(&c) = classes.iter().find(|&&c| c >= config.classes) {
        return Err(ModelError::Shape(format!(
            "category {c} is out of range for {} categories",
            config.classes
        )));
    }
    Ok(())
}

/// The balls of `radius` about `centres` over `below`, as rows over the batch.
fn grouping(
    below: &Level,
    centres: &Level,
    radius: f32,
    samples: usize,
    device: &Device,
) -> Grouping {
    let (mut rows, mut offsets) = (Vec::new(), Vec::new());
    let mut base = 0;
    for (points, centres) in below.iter().zip(centres) {
        let picked = ball_query(points, centres, radius, samples);
        for (chunk, c) in picked.chunks_exact(samples).zip(centres) {
            for &k in chunk {
                rows.push((base + k) as i64);
                offsets.extend((0..3).map(|a| points[k][a] - c[a]));
            }
        }
        base += points.len();
    }
    let count = rows.len();
    Grouping {
        rows: Tensor::from_data(TensorData::new(rows, [count]), device),
        offsets: Tensor::from_data(TensorData::new(offsets, [count, 3]), device),
        samples,
    }
}

/// The three nearest points of `above` for every point of `below`, as rows over the batch.
fn propagation(below: &Level, above: &Level, device: &Device) -> Propagation {
    let (mut rows, mut weights) = (Vec::new(), Vec::new());
    let mut base = 0;
    for (unknown, known) in below.iter().zip(above) {
        for (index, weight) in three_nearest(unknown, known) {
            rows.extend(index.map(|k| (base + k) as i64));
            weights.extend(weight);
        }
        base += known.len();
    }
    let count = weights.len() / 3;
    Propagation {
        rows: Tensor::from_data(TensorData::new(rows, [3 * count]), device),
        weights: Tensor::from_data(TensorData::new(weights, [count, 3, 1]), device),
    }
}
