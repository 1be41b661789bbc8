//! A new stage is one `impl Stage` over a batch type of its own: a linear model that reads a
//! generated cache (the box size from the mean distance of the points, batched as just those
//! two tensors) trains through the same loop as DualPoseNet's two stages, with its own log
//! terms, checkpoints, exact resume and data-parallel replicas.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};
use dualpose_data::cache::{CacheWriter, Manifest, Record, Skipped};
use dualpose_data::instance::{Observed, Targets};
use dualpose_data::loader::{SamplerState, TrainingSet};
use dualpose_model::optim::{AdamSettings, Placement};
use dualpose_train::Schedule;
use dualpose_train::checkpoint;
use dualpose_train::{
    CheckpointHeader, Fresh, Logged, MakeBatch, Stage, StageBatch, StageFacts, StepLoss,
};
use dualpose_train::{Quiet, Run, RunFolder, RunSettings, StageSummary, TrainOptions};
use serde::{Deserialize, Serialize};

const GRID: usize = 4;
const POINTS: usize = 8;
const RECORDS: usize = 24;

/// A cache of records whose target size is twice the mean absolute point coordinate.
fn write_cache(dir: &Path) -> Arc<TrainingSet> {
    let mut writer = CacheWriter::create(dir, GRID, POINTS, 10).expect("cache");
    for r in 0..RECORDS {
        let scale = 0.05 + 0.01 * r as f32;
        let points: Vec<[f32; 3]> = (0..POINTS)
            .map(|k| {
                let a = (r * POINTS + k) as f32;
                [
                    scale * (a * 0.7).sin(),
                    0.5 * scale * (a * 1.3).cos(),
                    2.0 * scale * (a * 0.4).sin(),
                ]
            })
            .collect();
        let mean = |axis: usize| 2.0 * points.iter().map(|p| p[axis].abs()).sum::<f32>() / 8.0;
        let record = Record {
            class_id: 1,
            instance_id: 1,
            image: r as u32,
            observed: Observed {
                dis: vec![0.1; GRID * GRID],
                rgb: vec![0.0; 3 * GRID * GRID],
                points: points.clone(),
                colours: vec![[0.0; 3]; POINTS],
                centroid: Default::default(),
                pixel_count: 100,
            },
            targets: Some(Targets {
                translation: [0.0; 3],
                size: [mean(0), mean(1), mean(2)],
                quaternion: [1.0, 0.0, 0.0, 0.0],
            }),
        };
        writer.push(&record).expect("record");
    }
    let manifest = Manifest {
        format: 0,
        config_hash: "toy".into(),
        grid: 0,
        n_points: 0,
        record_bytes: 0,
        record_form: Default::default(),
        shards: Vec::new(),
        images: (0..RECORDS).map(|r| format!("toy/{r}")).collect(),
        classes: Vec::new(),
        skipped: Skipped::default(),
        warnings: Vec::new(),
        incomplete: Vec::new(),
        unreadable: Vec::new(),
        source: serde_json::Value::Null,
    };
    writer.finish(manifest).expect("manifest");
    Arc::new(TrainingSet::open(&[dir.to_path_buf()]).expect("training set"))
}

/// The toy stage: `size = W · mean|p| + b`.
struct ToyStage {
    device: Device,
    last: usize,
}

/// The toy stage's `state.json`: the common header and its own setting.
#[derive(Serialize, Deserialize)]
struct ToyState {
    #[serde(flatten)]
    header: CheckpointHeader,
    inputs: usize,
}

impl ToyStage {
    fn autodiff(&self) -> Device {
        self.device.clone().autodiff()
    }
}

/// The toy stage's own batch: the mean absolute coordinates `[B, 3]` and the sizes `[B, 3]`.
struct ToyBatch {
    features: Tensor<2>,
    sizes: Tensor<2>,
    indices: Vec<usize>,
}

impl ToyBatch {
    fn of(records: &[Record], indices: Vec<usize>, device: &Device) -> Self {
        let b = records.len();
        let mut features = Vec::with_capacity(3 * b);
        let mut sizes = Vec::with_capacity(3 * b);
        for record in records {
            let points = &record.observed.points;
            for axis in 0..3 {
                let sum: f32 = points.iter().map(|p| p[axis].abs()).sum();
                features.push(sum / points.len() as f32);
            }
            sizes.extend(record.targets.map_or([0.0; 3], |t| t.size));
        }
        let tensor = |v: Vec<f32>| Tensor::from_data(TensorData::new(v, [b, 3]), device);
        Self {
            features: tensor(features),
            sizes: tensor(sizes),
            indices,
        }
    }
}

impl StageBatch for ToyBatch {
    fn len(&self) -> usize {
        self.indices.len()
    }

    fn indices(&self) -> &[usize] {
        &self.indices
    }

    fn split(&self, parts: usize) -> Result<Vec<Self>, String> {
        let size = self.len() / parts.max(1);
        if parts == 0 || size * parts != self.len() {
            return Err(format!("{} does not split in {parts}", self.len()));
        }
        Ok((0..parts)
            .map(|r| ToyBatch {
                features: self.features.clone().narrow(0, r * size, size),
                sizes: self.sizes.clone().narrow(0, r * size, size),
                indices: self.indices[r * size..(r + 1) * size].to_vec(),
            })
            .collect())
    }

    fn moved_to(self, device: &Device) -> Self {
        ToyBatch {
            features: self.features.to_device(device),
            sizes: self.sizes.to_device(device),
            indices: self.indices,
        }
    }
}

impl Stage for ToyStage {
    type Module = Linear;
    type Batch = ToyBatch;

    fn facts(&self) -> StageFacts {
        StageFacts {
            label: "toy stage".into(),
            folder: "toy".into(),
            lr_key: "toy.lr".into(),
            terms: vec!["mse".into(), "size".into()],
            logged: Logged::Total,
            first_step: 0,
            last_step: self.last,
            schedule: Schedule::step(0.05, 0.5, 40, 0.0),
            adam: AdamSettings::default(),
            placement: Placement::Host,
            data_parallel: true,
        }
    }

    fn device(&self) -> &Device {
        &self.device
    }

    fn batcher(&self) -> MakeBatch<ToyBatch> {
        let device = self.autodiff();
        Box::new(move |records, indices, _| Ok(ToyBatch::of(&records, indices, &device)))
    }

    fn fresh(&self) -> dualpose_train::Result<Fresh<Linear>> {
        // A fixed start, not the device's random generator, which tests running beside this
        // one share.
        let linear =
            LinearConfig::new(3, 3).with_initializer(Initializer::Constant { value: 0.05 });
        Ok(Fresh {
            module: linear.init(&self.autodiff()),
            step: 0,
            sampler: SamplerState {
                seed: 3,
                epoch: 0,
                position: 0,
            },
        })
    }

    fn module_for(&self, dir: &Path, state: serde_json::Value) -> dualpose_train::Result<Linear> {
        let state: ToyState = checkpoint::state_from(dir, state)?;
        assert_eq!(state.inputs, 3);
        Ok(LinearConfig::new(3, 3).init(&self.autodiff()))
    }

    fn loss(&self, linear: &Linear, batch: &ToyBatch) -> dualpose_train::Result<StepLoss> {
        let error = linear.forward(batch.features.clone()) - batch.sizes.clone();
        let mse = error.powi_scalar(2).mean();
        Ok(StepLoss {
            total: mse.clone(),
            terms: vec![
                ("mse".into(), mse),
                ("size".into(), batch.sizes.clone().mean()),
            ],
        })
    }

    fn state_json(&self, header: CheckpointHeader) -> dualpose_train::Result<String> {
        Ok(serde_json::to_string_pretty(&ToyState {
            header,
            inputs: 3,
        })?)
    }
}

fn settings() -> RunSettings {
    RunSettings {
        batch_size: 4,
        augment: Default::default(),
        log_every: 1,
        checkpoint_every: 10,
        keep: 2,
        keep_best: true,
        eval_every: 0,
        plots: true,
        shares: Vec::new(),
    }
}

/// Trains the toy stage in `run` to step `last` on `devices`.
fn train_toy(
    set: &Arc<TrainingSet>,
    run: &Path,
    devices: &[Device],
    last: usize,
    resume: bool,
) -> dualpose_train::Result<StageSummary> {
    let options = TrainOptions {
        resume,
        ..TrainOptions::default()
    };
    let run = Run::new(
        RunFolder::lock(run)?,
        set.clone(),
        devices,
        settings(),
        options,
    )?;
    let stage = ToyStage {
        device: devices[0].clone(),
        last,
    };
    run.train(&stage, &Quiet)
}

fn cache() -> (tempfile::TempDir, Arc<TrainingSet>) {
    let dir = tempfile::tempdir().expect("temporary folder");
    let set = write_cache(&dir.path().join("cache"));
    (dir, set)
}

fn log_text(run: &Path) -> Vec<String> {
    // Throughput differs between runs; everything else must not.
    std::fs::read_to_string(run.join("toy/log.jsonl"))
        .expect("log")
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).expect("json");
            v.as_object_mut().expect("object").remove("samples_per_s");
            v.to_string()
        })
        .collect()
}

#[test]
fn a_toy_stage_trains_through_the_core_with_its_own_terms_and_files() {
    let (dir, set) = cache();
    let run = dir.path().join("run");
    let summary = train_toy(&set, &run, &[Device::flex()], 80, false).expect("training");
    assert_eq!(summary.steps, 80);
    assert_eq!(summary.log.len(), 80);
    let (first, last) = (&summary.log[0], &summary.log[79]);
    assert!(
        last.loss < first.loss / 10.0,
        "{} -> {}",
        first.loss,
        last.loss
    );
    assert_eq!(last.term("mse"), Some(last.loss));
    assert!(last.term("size").is_some_and(|s| s > 0.0));
    assert_eq!(
        (first.lr, last.lr),
        (0.05, 0.025),
        "the schedule halves at step 40"
    );
    let stored: PathBuf = run.join("toy/checkpoints/step-00000080");
    assert_eq!(summary.checkpoint.as_deref(), Some(stored.as_path()));
    let kept = checkpoint::list(&run.join("toy/checkpoints")).expect("list");
    assert_eq!(kept.iter().map(|(s, _)| *s).collect::<Vec<_>>(), [70, 80]);
    let line = &std::fs::read_to_string(run.join("toy/log.jsonl")).expect("log");
    assert!(line.starts_with("{\"step\":1,\"loss\":") && line.contains("\"mse\":"));
    assert!(run.join("toy/plots/loss.png").is_file());
    // A second run on the folder without resume is refused; nothing is overwritten.
    let err = train_toy(&set, &run, &[Device::flex()], 90, false).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    assert!(matches!(
        err.root(),
        dualpose_train::TrainError::WouldOverwrite { dir, .. } if dir.ends_with("toy")
    ));
    assert_eq!(log_text(&run).len(), 80);
}

#[test]
fn a_toy_stage_resumes_exactly() {
    let (dir, set) = cache();
    let device = [Device::flex()];
    let whole = dir.path().join("whole");
    train_toy(&set, &whole, &device, 50, false).expect("whole run");
    let parts = dir.path().join("parts");
    train_toy(&set, &parts, &device, 30, false).expect("first part");
    train_toy(&set, &parts, &device, 50, true).expect("resumed");
    assert_eq!(log_text(&whole), log_text(&parts));
    let weights = |run: &Path| {
        let stage = ToyStage {
            device: Device::flex(),
            last: 50,
        };
        let dir = run.join("toy/checkpoints/step-00000050");
        let state = checkpoint::read_state_as(&dir).expect("state.json");
        let module = stage.module_for(&dir, state).expect("the module");
        let header: dualpose_train::CheckpointHeader =
            checkpoint::read_state_as(&dir).expect("its header");
        let linear = checkpoint::load_weights(&dir, &header.checksums, module).expect("checkpoint");
        linear
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32")
    };
    assert_eq!(weights(&whole), weights(&parts));
}

#[test]
fn two_replicas_train_a_toy_stage_like_one_device() {
    let (dir, set) = cache();
    let one =
        train_toy(&set, &dir.path().join("one"), &[Device::flex()], 12, false).expect("one device");
    let pair = [Device::flex(), Device::flex()];
    let two = train_toy(&set, &dir.path().join("two"), &pair, 12, false).expect("two replicas");
    for (a, b) in one.log.iter().zip(&two.log) {
        assert_eq!(a.step, b.step);
        assert!(
            (a.loss - b.loss).abs() <= 1e-5 * a.loss.max(1e-6),
            "{a:?} vs {b:?}"
        );
        assert_eq!(a.terms.names().collect::<Vec<_>>(), ["mse", "size"]);
    }
    let three = [Device::flex(), Device::flex(), Device::flex()];
    let err = train_toy(&set, &dir.path().join("three"), &three, 12, false).unwrap_err();
    assert!(
        err.to_string()
            .contains("does not split evenly over 3 devices"),
        "{err}"
    );
}
