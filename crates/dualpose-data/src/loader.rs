//! Batches for training from one or more caches (concatenated, as the official REAL275 recipe
//! trains on CAMERA + REAL), in a seeded order that can be resumed exactly, with optional
//! augmentation, prefetched on a background thread.
//!
//! Burn-free: records are stacked into flat `f32` arrays; the trainer's Burn `Dataset` and
//! `Batcher` (in the binary) wrap [`TrainingSet`] and [`stack`] and run inside [`Loader`].

use std::path::PathBuf;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::DataError;
use crate::cache::{Cache, Record};

/// Several caches read as one sequence of records.
#[derive(Debug)]
pub struct TrainingSet {
    caches: Vec<Cache>,
    starts: Vec<usize>,
    grid: usize,
    n_points: usize,
}

impl TrainingSet {
    /// Opens the caches in `dirs`; they must share the grid and point count.
    pub fn open(dirs: &[PathBuf]) -> Result<Self, DataError> {
        let mut caches = Vec::with_capacity(dirs.len());
        let mut starts = vec![0];
        for dir in dirs {
            let cache = Cache::open(dir)?;
            starts.push(starts[starts.len() - 1] + cache.len());
            caches.push(cache);
        }
        let Some(first) = caches.first() else {
            return Err(DataError::format(
                &PathBuf::from("."),
                "no training cache given",
            ));
        };
        let (grid, n_points) = (first.manifest().grid, first.manifest().n_points);
        for (dir, cache) in dirs.iter().zip(&caches) {
            let m = cache.manifest();
            if (m.grid, m.n_points) != (grid, n_points) {
                return Err(DataError::format(
                    dir,
                    format!(
                        "grid {} / {} points differ from the first cache's {grid} / {n_points}",
                        m.grid, m.n_points
                    ),
                ));
            }
        }
        Ok(Self {
            caches,
            starts,
            grid,
            n_points,
        })
    }

    /// The record indices of each cache, in order.
    pub fn source_ranges(&self) -> Vec<std::ops::Range<usize>> {
        self.starts.windows(2).map(|w| w[0]..w[1]).collect()
    }

    /// Records over all caches.
    pub fn len(&self) -> usize {
        self.starts[self.starts.len() - 1]
    }

    /// Whether there is no record.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Grid size of the maps.
    pub fn grid(&self) -> usize {
        self.grid
    }

    /// Points per record.
    pub fn n_points(&self) -> usize {
        self.n_points
    }

    /// Record `index` over the concatenation; past the end, an error naming the index.
    pub fn get(&self, index: usize) -> Result<Record, DataError> {
        let cache = self
            .starts
            .partition_point(|&s| s <= index)
            .checked_sub(1)
            .and_then(|k| Some((k, self.caches.get(k)?)));
        match cache {
            Some((k, cache)) => cache.get(index - self.starts[k]),
            None => Err(DataError::format(
                &PathBuf::from("."),
                format!("record {index} is past the end ({})", self.len()),
            )),
        }
    }

    /// Checks every shard of every cache against its checksum.
    pub fn verify(&self) -> Result<(), DataError> {
        self.caches.iter().try_for_each(Cache::verify)
    }
}

/// Optional augmentation (off by default; the official training has none).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Augment {
    /// Gaussian noise (metres) on the sampled points and on the occupied distance cells.
    #[serde(default)]
    pub point_jitter: f64,
    /// Uniform per-instance offset in `[-c, c]` on every occupied colour cell (normalised units).
    #[serde(default)]
    pub colour_jitter: f64,
    /// DenseFusion's colour jitter, torchvision's `ColorJitter(0.2, 0.2, 0.2, 0.05)`
    /// ([`crate::colour::ColourJitter::OFFICIAL`]), on the instance's colours (its occupied
    /// colour cells and its points' colours, with one draw), before `colour_jitter`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub colour_adjust: bool,
}

/// A batch as flat arrays, batch-major.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchArrays {
    /// Instances.
    pub batch: usize,
    /// Grid size n.
    pub grid: usize,
    /// Points per instance N.
    pub n_points: usize,
    /// `[B, n, n, 1]`.
    pub dis: Vec<f32>,
    /// `[B, n, n, 3]`.
    pub rgb: Vec<f32>,
    /// `[B, N, 3]`.
    pub points: Vec<f32>,
    /// `[B, 4]`.
    pub quaternion: Vec<f32>,
    /// `[B, 3]`.
    pub translation: Vec<f32>,
    /// `[B, 3]`.
    pub size: Vec<f32>,
    /// Class id per instance.
    pub classes: Vec<u8>,
    /// Record indices (over the concatenation).
    pub indices: Vec<usize>,
}

fn gaussian<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Applies the augmentation to one record's network input (the targets are left alone).
pub fn augment_record<R: Rng + ?Sized>(record: &mut Record, augment: &Augment, rng: &mut R) {
    let o = &mut record.observed;
    if augment.point_jitter > 0.0 {
        let sigma = augment.point_jitter;
        for d in o.dis.iter_mut().filter(|d| **d > 0.0) {
            *d = (*d + (sigma * gaussian(rng)) as f32).max(1e-6);
        }
        for q in o.points.iter_mut().flatten() {
            *q += (sigma * gaussian(rng)) as f32;
        }
    }
    if augment.colour_adjust {
        adjust_colours(o, rng);
    }
    if augment.colour_jitter > 0.0 {
        let shift: Vec<f32> = (0..3)
            .map(|_| rng.random_range(-augment.colour_jitter..=augment.colour_jitter) as f32)
            .collect();
        for (cell, d) in o.dis.iter().enumerate() {
            if *d > 0.0 {
                for (value, offset) in o.rgb[3 * cell..3 * cell + 3].iter_mut().zip(&shift) {
                    *value += offset;
                }
            }
        }
    }
}

/// [`Augment::colour_adjust`] on one instance: its occupied cells' and points' colours, back in
/// `[0, 1]` from their normalised form, jittered together and normalised again.
fn adjust_colours<R: Rng + ?Sized>(o: &mut crate::instance::Observed, rng: &mut R) {
    use crate::instance::{normalise_unit_colour, unit_colour};
    let occupied: Vec<usize> = (0..o.dis.len()).filter(|&i| o.dis[i] > 0.0).collect();
    let mut colours: Vec<[f32; 3]> = occupied
        .iter()
        .map(|&i| unit_colour(&o.rgb[3 * i..3 * i + 3]))
        .chain(o.colours.iter().map(|c| unit_colour(c)))
        .collect();
    crate::colour::ColourJitter::OFFICIAL.apply(&mut colours, rng);
    for (&i, c) in occupied.iter().zip(&colours) {
        o.rgb[3 * i..3 * i + 3].copy_from_slice(&normalise_unit_colour(c));
    }
    for (point, c) in o.colours.iter_mut().zip(&colours[occupied.len()..]) {
        *point = normalise_unit_colour(c);
    }
}

/// Stacks records of one grid and point count into a batch; records without targets get zero
/// targets (identity rotation). `indices` are the records' positions, kept for the caller.
pub fn stack(records: &[Record], indices: Vec<usize>) -> Result<BatchArrays, DataError> {
    let Some(first) = records.first() else {
        return Err(DataError::format(
            &PathBuf::from("."),
            "an empty batch cannot be stacked",
        ));
    };
    let (cells, p) = (first.observed.dis.len(), first.observed.points.len());
    let grid = (cells as f64).sqrt().round() as usize;
    if grid * grid != cells {
        return Err(DataError::format(
            &PathBuf::from("."),
            format!(
                "record of image {} instance {} has {cells} map cells, not a square grid",
                first.image, first.instance_id
            ),
        ));
    }
    let b = records.len();
    let mut out = BatchArrays {
        batch: b,
        grid,
        n_points: p,
        dis: Vec::with_capacity(b * cells),
        rgb: Vec::with_capacity(b * cells * 3),
        points: Vec::with_capacity(b * p * 3),
        quaternion: Vec::with_capacity(b * 4),
        translation: Vec::with_capacity(b * 3),
        size: Vec::with_capacity(b * 3),
        classes: Vec::with_capacity(b),
        indices,
    };
    for record in records {
        let o = &record.observed;
        if o.dis.len() != cells || o.rgb.len() != 3 * cells || o.points.len() != p {
            return Err(DataError::format(
                &PathBuf::from("."),
                format!(
                    "record of image {} instance {} has {} cells / {} points; the batch has {cells} / {p}",
                    record.image,
                    record.instance_id,
                    o.dis.len(),
                    o.points.len()
                ),
            ));
        }
        out.dis.extend_from_slice(&o.dis);
        out.rgb.extend_from_slice(&o.rgb);
        out.points.extend(o.points.iter().flatten());
        let t = record.targets.unwrap_or(crate::instance::Targets {
            translation: [0.0; 3],
            size: [0.0; 3],
            quaternion: [1.0, 0.0, 0.0, 0.0],
        });
        out.quaternion.extend_from_slice(&t.quaternion);
        out.translation.extend_from_slice(&t.translation);
        out.size.extend_from_slice(&t.size);
        out.classes.push(record.class_id);
    }
    Ok(out)
}

/// Record `index` of `set`, or an error naming the index past the end.
pub fn fetch(set: &TrainingSet, index: usize) -> Result<Record, DataError> {
    set.get(index)
}

/// The records `indices` from `fetch`, each augmented in index order from `rng`.
fn fetch_augmented<R: Rng + ?Sized>(
    indices: &[usize],
    fetch: impl Fn(usize) -> Result<Record, DataError>,
    augment: &Augment,
    rng: &mut R,
) -> Result<Vec<Record>, DataError> {
    indices
        .iter()
        .map(|&index| {
            let mut record = fetch(index)?;
            augment_record(&mut record, augment, rng);
            Ok(record)
        })
        .collect()
}

/// Fetches, augments (in index order, from `rng`) and stacks the records `indices` of `set`.
pub fn gather<R: Rng + ?Sized>(
    set: &TrainingSet,
    indices: &[usize],
    augment: &Augment,
    rng: &mut R,
) -> Result<BatchArrays, DataError> {
    let records = fetch_augmented(indices, |i| fetch(set, i), augment, rng)?;
    stack(&records, indices.to_vec())
}

/// Where the sampler stands: the state a checkpoint stores to resume the data order exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SamplerState {
    /// Seed of the epoch permutations and augmentation.
    pub seed: u64,
    /// Current epoch (0-based).
    pub epoch: u64,
    /// Next position in the epoch's permutation.
    pub position: usize,
}

/// Batches of a fixed size over shuffled epochs; a batch never straddles two epochs (the
/// remainder of an epoch is dropped, as a `drop_last` loader). An epoch is a permutation of
/// every record, or with [`EpochSampler::mixed`] a draw of fixed shares from each source.
#[derive(Debug, Clone)]
pub struct EpochSampler {
    len: usize,
    batch: usize,
    state: SamplerState,
    order: Vec<usize>,
    mix: Option<Mix>,
}

/// The sources of a mixed epoch: each one's records and its share of the epoch.
#[derive(Debug, Clone)]
struct Mix {
    sources: Vec<std::ops::Range<usize>>,
    counts: Vec<usize>,
}

impl EpochSampler {
    /// A sampler over `len` records resuming at `state`.
    pub fn new(len: usize, batch: usize, state: SamplerState) -> Result<Self, String> {
        if batch == 0 || len < batch {
            return Err(format!(
                "a batch of {batch} needs at least that many records; the training set has {len}"
            ));
        }
        let mut sampler = Self {
            len,
            batch,
            state,
            order: Vec::new(),
            mix: None,
        };
        sampler.order = sampler.permutation(state.epoch);
        Ok(sampler)
    }

    /// A sampler whose every epoch (as many records as all `sources` together) draws
    /// `shares[k]` of its records from source `k` (a range of record indices) and shuffles
    /// them, as the official VI-Net dataset's `reset` mixes CAMERA and REAL: the first sources
    /// get `floor(share * len)` records, the last the rest; a source with more records than its
    /// count gives distinct ones, one with as many or fewer draws with repetition. `shares`
    /// must be positive, one per source, summing to 1.
    pub fn mixed(
        sources: &[std::ops::Range<usize>],
        shares: &[f64],
        batch: usize,
        state: SamplerState,
    ) -> Result<Self, String> {
        if sources.len() != shares.len() || sources.is_empty() {
            return Err(format!(
                "{} shares for {} training sources",
                shares.len(),
                sources.len()
            ));
        }
        let total: f64 = shares.iter().sum();
        if shares.iter().any(|s| !(s.is_finite() && *s > 0.0)) || (total - 1.0).abs() > 1e-6 {
            return Err(format!("shares {shares:?} must be positive and sum to 1"));
        }
        if let Some(k) = sources.iter().position(|r| r.is_empty()) {
            return Err(format!(
                "training source {k} holds no record to draw its share from"
            ));
        }
        let len: usize = sources.iter().map(|r| r.len()).sum();
        let mut counts: Vec<usize> = shares[..shares.len() - 1]
            .iter()
            .map(|s| (s * len as f64) as usize)
            .collect();
        counts.push(len - counts.iter().sum::<usize>().min(len));
        let mut sampler = Self::new(len, batch, state)?;
        sampler.mix = Some(Mix {
            sources: sources.to_vec(),
            counts,
        });
        sampler.order = sampler.permutation(state.epoch);
        Ok(sampler)
    }

    fn permutation(&self, epoch: u64) -> Vec<usize> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.state.seed);
        rng.set_stream(epoch);
        let mut order: Vec<usize> = match &self.mix {
            None => (0..self.len).collect(),
            Some(mix) => mix
                .sources
                .iter()
                .zip(&mix.counts)
                .flat_map(|(range, &count)| draw(range, count, &mut rng))
                .collect(),
        };
        for i in (1..order.len()).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        order
    }

    /// The state before the next batch.
    pub fn state(&self) -> SamplerState {
        self.state
    }

    /// The next batch of record indices.
    pub fn next_batch(&mut self) -> Vec<usize> {
        if self.state.position + self.batch > self.len {
            self.state.epoch += 1;
            self.state.position = 0;
            self.order = self.permutation(self.state.epoch);
        }
        let start = self.state.position;
        self.state.position += self.batch;
        self.order[start..start + self.batch].to_vec()
    }
}

/// `count` record indices of `range`: distinct (a partial shuffle) when the range holds more,
/// else drawn with repetition (numpy's `choice` with and without `replace`, as the official
/// dataset switches).
fn draw(range: &std::ops::Range<usize>, count: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    if range.len() > count {
        let mut all: Vec<usize> = range.clone().collect();
        for i in 0..count {
            let j = rng.random_range(i..all.len());
            all.swap(i, j);
        }
        all.truncate(count);
        all
    } else {
        (0..count)
            .map(|_| rng.random_range(range.clone()))
            .collect()
    }
}

/// A batch with the sampler state after it (what a checkpoint taken after this step stores).
pub type LoadedBatch<B> = (Result<B, DataError>, SamplerState);

/// The batch generator of the augmentation at a sampler state: a resumed run augments exactly as
/// an uninterrupted one.
/// The random draws of one batch: seeded by the data order before it, so a resumed run draws
/// the same. The loader augments the records with it, then hands it on to the batching
/// function for draws of its own.
pub type BatchRng = ChaCha8Rng;

fn augmentation_rng(state: SamplerState) -> BatchRng {
    let mut rng = ChaCha8Rng::seed_from_u64(state.seed ^ 0x5eed_a06e_0000_0000);
    rng.set_stream(
        state
            .epoch
            .wrapping_mul(1 << 32)
            .wrapping_add(state.position as u64),
    );
    rng
}

/// Loads batches on a background thread, `depth` ahead of the consumer: the sampler's indices,
/// each record from `fetch` (a dataset's `get`), augmented, then the whole batch through `batch`
/// (a batcher, with the batch's random draws). The same contract as a Burn data loader over a
/// `Dataset` and a `Batcher`, with a data order that resumes exactly.
pub struct Loader<B> {
    receiver: Receiver<LoadedBatch<B>>,
    worker: Option<std::thread::JoinHandle<()>>,
}

impl<B: Send + 'static> Loader<B> {
    /// Starts loading from `sampler`.
    pub fn start<F, S>(
        fetch: F,
        batch: S,
        mut sampler: EpochSampler,
        augment: Augment,
        depth: usize,
    ) -> Self
    where
        F: Fn(usize) -> Result<Record, DataError> + Send + 'static,
        S: Fn(Vec<Record>, Vec<usize>, &mut BatchRng) -> Result<B, DataError> + Send + 'static,
    {
        let (sender, receiver): (SyncSender<LoadedBatch<B>>, _) = sync_channel(depth.max(1));
        let worker = std::thread::spawn(move || {
            loop {
                let before = sampler.state();
                let indices = sampler.next_batch();
                let mut rng = augmentation_rng(before);
                let loaded = fetch_augmented(&indices, &fetch, &augment, &mut rng)
                    .and_then(|records| batch(records, indices, &mut rng));
                if sender.send((loaded, sampler.state())).is_err() {
                    break;
                }
            }
        });
        Self {
            receiver,
            worker: Some(worker),
        }
    }

    /// The next batch (blocks until it is ready).
    pub fn next_batch(&self) -> Option<LoadedBatch<B>> {
        self.receiver.recv().ok()
    }
}

impl<B> Drop for Loader<B> {
    fn drop(&mut self) {
        // Dropping the receiver ends the worker at its next send.
        let (_, empty) = sync_channel::<LoadedBatch<B>>(1);
        let receiver = std::mem::replace(&mut self.receiver, empty);
        drop(receiver);
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mixed_sampler_draws_each_source_s_share_and_resumes_exactly() {
        let state = SamplerState {
            seed: 3,
            epoch: 0,
            position: 0,
        };
        // 300 CAMERA-like records and 100 REAL-like ones, 75 % and 25 %: an epoch of 400 draws
        // 300 distinct from the first (as many as it has: with repetition) and 100 from the
        // second (with repetition, as the official `choice`).
        let sources = [0..300, 300..400];
        let mut sampler = EpochSampler::mixed(&sources, &[0.75, 0.25], 40, state).unwrap();
        let epoch: Vec<usize> = (0..10).flat_map(|_| sampler.next_batch()).collect();
        let first = epoch.iter().filter(|&&i| i < 300).count();
        assert_eq!((first, epoch.len() - first), (300, 100));
        // A share smaller than the source gives distinct records.
        let mut small = EpochSampler::mixed(&sources, &[0.5, 0.5], 40, state).unwrap();
        let mut camera: Vec<usize> = (0..10)
            .flat_map(|_| small.next_batch())
            .filter(|&i| i < 300)
            .collect();
        assert_eq!(camera.len(), 200);
        camera.sort_unstable();
        camera.dedup();
        assert_eq!(camera.len(), 200, "distinct");
        // The next epoch differs, and a sampler resumed mid-epoch continues the same order.
        let mut resumed = EpochSampler::mixed(&sources, &[0.75, 0.25], 40, state).unwrap();
        for _ in 0..13 {
            resumed.next_batch();
        }
        let at = resumed.state();
        let mut again = EpochSampler::mixed(&sources, &[0.75, 0.25], 40, at).unwrap();
        assert_eq!(again.next_batch(), resumed.next_batch());
        assert_ne!(sampler.next_batch(), epoch[..40].to_vec());
        // Shares that do not fit are refused.
        for shares in [&[0.5, 0.4][..], &[1.0][..], &[1.2, -0.2][..]] {
            assert!(
                EpochSampler::mixed(&sources, shares, 40, state).is_err(),
                "{shares:?}"
            );
        }
    }

    #[test]
    fn sampler_covers_each_epoch_once_and_resumes_exactly() {
        let state = SamplerState {
            seed: 9,
            epoch: 0,
            position: 0,
        };
        let mut sampler = EpochSampler::new(10, 3, state).unwrap();
        let mut first_epoch: Vec<usize> = (0..3).flat_map(|_| sampler.next_batch()).collect();
        first_epoch.sort_unstable();
        first_epoch.dedup();
        assert_eq!(
            first_epoch.len(),
            9,
            "three distinct batches, the remainder dropped"
        );
        let saved = sampler.state();
        let continued: Vec<Vec<usize>> = (0..5).map(|_| sampler.next_batch()).collect();
        let mut resumed = EpochSampler::new(10, 3, saved).unwrap();
        let again: Vec<Vec<usize>> = (0..5).map(|_| resumed.next_batch()).collect();
        assert_eq!(continued, again);
        assert_eq!(resumed.state().epoch, 2);
        assert!(
            EpochSampler::new(2, 3, state)
                .unwrap_err()
                .contains("at least")
        );
    }
}
