//! The TOML configuration of training, preparation, evaluation and inference, with `--set`
//! overrides. Unknown keys and invalid values are errors that name the key; every dataset
//! section is tagged by `kind` (`nocs` when absent) and takes exactly its own keys.

use std::path::{Path, PathBuf};

use dualpose_data::loader::Augment;
use dualpose_data::nocs::Style;
use dualpose_data::prepare::PoseSource;
use dualpose_geometry::iou::IouMode;
use dualpose_model::infer::InferConfig;
use dualpose_model::iterative::ResidualRefinerConfig;
use dualpose_model::loss::{Loss, LossKind};
use dualpose_model::optim::{AdamForm, AdamSettings, Placement};
use dualpose_model::refine::RefineConfig;
use dualpose_model::vinet::pointnet::TsNetConfig;
use dualpose_model::{DualPoseNetConfig, VINetConfig};
use serde::{Deserialize, Serialize};

use crate::error::{Context, Result, TrainError, fail};
use crate::schedule::ScheduleKind;

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Datasets, caches and batching.
    #[serde(default)]
    pub data: DataSection,
    /// The network, resolved when the file is read from `[model]`: its `kind` (`dualposenet`,
    /// the default, or `vinet`), a preset (`paper`, the default, or `small`), for DualPoseNet
    /// a Table 1 `variant`, and any field of the kind's configuration over them.
    #[serde(default)]
    pub model: ModelConfig,
    /// Optimisation.
    #[serde(default)]
    pub optim: OptimSection,
    /// Where training runs.
    #[serde(default)]
    pub train: TrainSection,
    /// Checkpointing.
    #[serde(default)]
    pub checkpoint: CheckpointSection,
    /// Logging.
    #[serde(default)]
    pub log: LogSection,
    /// Evaluation.
    #[serde(default)]
    pub eval: EvalSection,
    /// Test-time refinement.
    #[serde(default)]
    pub refine: RefineConfig,
    /// Inference.
    #[serde(default)]
    pub infer: InferConfig,
    /// DualPoseNet (Iterative), the second stage.
    #[serde(default)]
    pub iterative: IterativeSection,
    /// VI-Net's training settings (with `[model] kind = "vinet"`).
    #[serde(default)]
    pub vinet: VINetSection,
}

/// The network a configuration trains: the model registry's configuration types by `[model]
/// kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind")]
pub enum ModelConfig {
    /// DualPoseNet (`kind = "dualposenet"`, the default).
    #[serde(rename = "dualposenet")]
    DualPoseNet(DualPoseNetConfig),
    /// VI-Net's rotation network (`kind = "vinet"`).
    #[serde(rename = "vinet")]
    VINet(VINetConfig),
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self::DualPoseNet(DualPoseNetConfig::paper())
    }
}

impl ModelConfig {
    /// The `kind` names, for messages.
    pub const KINDS: [&str; 2] = ["dualposenet", "vinet"];

    /// The kind's name as `[model] kind` spells it.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::DualPoseNet(_) => "dualposenet",
            Self::VINet(_) => "vinet",
        }
    }
}

/// `[vinet]`: how VI-Net trains (the official `config/base.yaml` and `provider/dataset.py`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VINetSection {
    /// Points per instance the caches keep, which the maps are built from (official
    /// `sample_num` 2048).
    pub points: usize,
    /// Weight of the two viewpoint classifiers' focal losses (official `vp_weight` 100).
    pub viewpoint_weight: f64,
    /// The training maps are centred by the ground-truth translation plus a uniform offset in
    /// `[-t, t]` per axis (metres; official 0.02).
    pub translation_noise: f64,
    /// ... and divided by the ground-truth diagonal over a uniform factor in this range
    /// (official 0.8 to 1.2).
    pub scale_noise: [f64; 2],
    /// Each training instance is turned about its own axes by three angles drawn uniformly in
    /// `[-d, d]` degrees (official 20; 0: off).
    pub rotation_degrees: f64,
    /// The official colour handling: torchvision's `ColorJitter(0.2, 0.2, 0.2, 0.05)` on every
    /// instance and, on CAMERA-style (synthetic) images, `rgb_add_noise`'s per-pixel parts.
    pub colour_augment: bool,
    /// The translation-and-size network (`[vinet.ts]`).
    pub ts: TsSection,
}

/// `[vinet.ts]`: VI-Net's translation-and-size network (PointNet++, the official `--mode ts`),
/// trained after the rotation network as its own stage in the run folder's `ts/`, on the same
/// points with the official augmentation (the random rotation, each object axis scaled by a
/// factor in `scale_noise`, the points centred by their mean and moved by `translation_noise`,
/// the colour handling). In the file: `enabled`, `steps`, a `preset` (`paper`, the default, or
/// `small`) and any field of [`TsNetConfig`] over it, resolved into `network` when read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TsSection {
    /// Whether the run trains it; without it VI-Net's rotation is evaluated on another model's
    /// translation and size (`dualpose eval --vinet`).
    pub enabled: bool,
    /// Its steps under `[optim]`'s schedule and Adam (0: `optim.max_steps`).
    pub steps: usize,
    /// Its network.
    pub network: TsNetConfig,
}

impl Default for TsSection {
    fn default() -> Self {
        Self {
            enabled: true,
            steps: 0,
            network: TsNetConfig::paper(),
        }
    }
}

impl Default for VINetSection {
    fn default() -> Self {
        Self {
            points: 2048,
            viewpoint_weight: dualpose_model::vinet::loss::VIEWPOINT_WEIGHT,
            translation_noise: 0.02,
            scale_noise: [0.8, 1.2],
            rotation_degrees: 20.0,
            colour_augment: true,
            ts: TsSection::default(),
        }
    }
}

/// Serde for the types that read and write themselves as text (`Style`, `IouMode`).
mod as_text {
    use std::fmt::Display;
    use std::str::FromStr;

    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<T: Display, S: Serializer>(value: &T, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&value.to_string())
    }

    pub fn deserialize<'de, T, D>(d: D) -> Result<T, D::Error>
    where
        T: FromStr<Err: Display>,
        D: Deserializer<'de>,
    {
        String::deserialize(d)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

fn default_style() -> Style {
    Style::Camera
}
fn default_classes() -> PathBuf {
    PathBuf::from("image_sets/classes.txt")
}
fn default_models() -> PathBuf {
    PathBuf::from("models")
}
fn default_pose_source() -> PoseSource {
    PoseSource::Coord
}

/// A LineMOD split: each object's `train.txt` or `test.txt`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinemodSplit {
    /// `train.txt`.
    Train,
    /// `test.txt`.
    #[default]
    Test,
}

impl LinemodSplit {
    /// The list file name of the split.
    pub fn file_name(self) -> &'static str {
        match self {
            Self::Train => "train.txt",
            Self::Test => "test.txt",
        }
    }
}

/// A NOCS-format training or validation split (CAMERA, REAL275, the generated datasets).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NocsSource {
    /// The folder holding `CAMERA/` or `Real/` and `obj_models/`. Defaults to `data.root`; a
    /// relative root is taken under `data.root` when that is set.
    #[serde(default)]
    pub root: PathBuf,
    /// `camera` or `real`.
    #[serde(with = "as_text", default = "default_style")]
    pub style: Style,
    /// Image list relative to `<root>/CAMERA` or `<root>/Real` (`train_list.txt`).
    pub list: String,
    /// Ground-truth pose source: `coord` (official RANSAC-Umeyama) or `labels` (`_label.pkl`).
    #[serde(default = "default_pose_source")]
    pub pose_source: PoseSource,
    /// CAMERA only: read `camera_full_depths/<image>_composed.png` (objects over the real
    /// background, as DPDN and IST-Net train) instead of the object-only depth.
    #[serde(default)]
    pub composed_depth: bool,
}

/// A YCB-Video training split (DenseFusion's layout).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YcbSource {
    /// The `YCB_Video_Dataset` folder (default `data.root`).
    #[serde(default)]
    pub root: PathBuf,
    /// List of frame prefixes relative to the root (`image_sets/train.txt`).
    pub list: String,
    /// `classes.txt` relative to the root.
    #[serde(default = "default_classes")]
    pub classes: PathBuf,
    /// Folder of `<class>/points.xyz` relative to the root.
    #[serde(default = "default_models")]
    pub models: PathBuf,
}

/// A LineMOD training split (DenseFusion's `Linemod_preprocessed`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinemodSource {
    /// The `Linemod_preprocessed` folder (default `data.root`).
    #[serde(default)]
    pub root: PathBuf,
    /// `train` or `test`: each object's list.
    pub list: LinemodSplit,
    /// Object ids (default: the 13 evaluated objects).
    #[serde(default)]
    pub objects: Vec<u32>,
}

/// One dataset split for training or validation, tagged by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum SourceSection {
    /// NOCS CAMERA / REAL275 / generated.
    Nocs(NocsSource),
    /// YCB-Video.
    Ycb(YcbSource),
    /// LineMOD.
    Linemod(LinemodSource),
}

impl SourceSection {
    /// The data root.
    pub fn root(&self) -> &Path {
        match self {
            Self::Nocs(s) => &s.root,
            Self::Ycb(s) => &s.root,
            Self::Linemod(s) => &s.root,
        }
    }

    fn root_mut(&mut self) -> &mut PathBuf {
        match self {
            Self::Nocs(s) => &mut s.root,
            Self::Ycb(s) => &mut s.root,
            Self::Linemod(s) => &mut s.root,
        }
    }

    /// The list the split reads, for messages.
    pub fn list_name(&self) -> String {
        match self {
            Self::Nocs(s) => s.list.clone(),
            Self::Ycb(s) => s.list.clone(),
            Self::Linemod(s) => s.list.file_name().to_string(),
        }
    }
}

/// A NOCS-format test split: frames and a folder of detection pickles (DualPoseNet's
/// segmentation results, SPD's Mask R-CNN results or the generator's), whose `image_path` names
/// each frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NocsTest {
    /// The folder the `image_path`s (without their leading `data/`) are relative to (default
    /// `data.root`).
    #[serde(default)]
    pub root: PathBuf,
    /// `camera` or `real` (intrinsics and depth encoding).
    #[serde(with = "as_text", default = "default_style")]
    pub style: Style,
    /// Folder of the detection pickles, relative to `root`.
    pub detections: PathBuf,
}

/// A YCB-Video test split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YcbTest {
    /// The `YCB_Video_Dataset` folder (default `data.root`).
    #[serde(default)]
    pub root: PathBuf,
    /// Frame list relative to the root (`image_sets/keyframe.txt`).
    pub list: String,
    /// `classes.txt` relative to the root.
    #[serde(default = "default_classes")]
    pub classes: PathBuf,
    /// Folder of `<class>/points.xyz`.
    #[serde(default = "default_models")]
    pub models: PathBuf,
    /// Folder of PoseCNN's results (`YCB_Video_toolbox/results_PoseCNN_RSS2018`, one
    /// `NNNNNN.mat` per keyframe by list position) relative to the root; when set, masks come from
    /// PoseCNN's segmentation, as DenseFusion and DualPoseNet evaluate, and an object whose class
    /// PoseCNN did not detect is a miss. Empty (default): the ground-truth label images.
    #[serde(default)]
    pub posecnn: PathBuf,
}

/// A LineMOD test split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinemodTest {
    /// The `Linemod_preprocessed` folder (default `data.root`).
    #[serde(default)]
    pub root: PathBuf,
    /// `test` (default) or `train`.
    #[serde(default)]
    pub list: LinemodSplit,
    /// Object ids (default: the 13).
    #[serde(default)]
    pub objects: Vec<u32>,
    /// Use the SegNet masks (`segnet_results/`) instead of the ground-truth masks.
    #[serde(default)]
    pub segnet: bool,
}

/// The test split of `dualpose eval`, tagged by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum TestSection {
    /// NOCS frames with detection pickles.
    Nocs(NocsTest),
    /// YCB-Video keyframes.
    Ycb(YcbTest),
    /// LineMOD test frames.
    Linemod(LinemodTest),
}

impl TestSection {
    fn root_mut(&mut self) -> &mut PathBuf {
        match self {
            Self::Nocs(s) => &mut s.root,
            Self::Ycb(s) => &mut s.root,
            Self::Linemod(s) => &mut s.root,
        }
    }
}

/// `[data]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSection {
    /// The dataset root: the default `root` of every source, the test split and the synthetic
    /// dataset, and the folder their relative roots are taken under (`--set data.root=/mnt/nocs`
    /// moves a whole config onto another disk). Consumed when the config is loaded: the resolved
    /// config names every root in full.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub root: Option<PathBuf>,
    /// Training sources, concatenated.
    #[serde(default)]
    pub train: Vec<SourceSection>,
    /// Validation split (evaluation during training).
    #[serde(default)]
    pub val: Option<SourceSection>,
    /// The test split for `dualpose eval`.
    #[serde(default)]
    pub test: Option<TestSection>,
    /// Generate a synthetic dataset first when missing.
    #[serde(default)]
    pub synthesize: Option<dualpose_data::synthesize::SynthSettings>,
    /// Where the caches go (`<cache_dir>/train-<k>`, `<cache_dir>/val`).
    #[serde(default = "default_cache_dir")]
    pub cache_dir: PathBuf,
    /// Instances per batch.
    #[serde(default = "default_batch")]
    pub batch_size: usize,
    /// Threads for preparation (0 = all cores).
    #[serde(default)]
    pub workers: usize,
    /// Instances with fewer pixels are skipped.
    #[serde(default = "default_min_points")]
    pub min_points: usize,
    /// Records per cache shard.
    #[serde(default = "default_shard_records")]
    pub shard_records: usize,
    /// Seed of point sampling and RANSAC in preparation.
    #[serde(default)]
    pub seed: u64,
    /// Training augmentation (off by default).
    #[serde(default)]
    pub augment: Augment,
    /// A frame that cannot be read: `"stop"` (default) names it and stops; `"skip"` leaves it
    /// out, counts it by kind and goes on (preparation lists it in the cache manifest,
    /// evaluation scores its ground truth as misses).
    #[serde(default)]
    pub on_error: dualpose_data::check::OnError,
    /// With `on_error = "skip"`, the most frames a split may leave out: a count (`100`) or a
    /// fraction of its frames (`0.01`, the default); past it the command stops with the list.
    #[serde(default)]
    pub max_skipped: dualpose_data::check::SkipLimit,
    /// How caches store records: `"exact"` (default, every value f32) or `"compact"` (a third
    /// of the size: distances and points in half precision, colours as their 8-bit values).
    #[serde(default)]
    pub cache_form: dualpose_data::cache::RecordForm,
    /// Each training source's share of every epoch, one per `[[data.train]]` in order, summing
    /// to 1 (`[0.75, 0.25]`: VI-Net's official CAMERA / REAL mix); empty (the default): every
    /// record once per epoch, the sources in proportion to their sizes.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub shares: Vec<f64>,
}

fn default_cache_dir() -> PathBuf {
    PathBuf::from("cache")
}
fn default_batch() -> usize {
    64
}
fn default_min_points() -> usize {
    64
}
fn default_shard_records() -> usize {
    4096
}

impl Default for DataSection {
    fn default() -> Self {
        Self {
            root: None,
            train: Vec::new(),
            val: None,
            test: None,
            synthesize: None,
            cache_dir: default_cache_dir(),
            batch_size: default_batch(),
            workers: 0,
            min_points: default_min_points(),
            shard_records: default_shard_records(),
            seed: 0,
            augment: Augment::default(),
            on_error: Default::default(),
            max_skipped: Default::default(),
            cache_form: Default::default(),
            shares: Vec::new(),
        }
    }
}

impl DataSection {
    /// `data.on_error` with its `data.max_skipped`.
    pub fn frame_policy(&self) -> dualpose_data::check::FramePolicy {
        dualpose_data::check::FramePolicy {
            on_error: self.on_error,
            max_skipped: self.max_skipped,
        }
    }
}

impl DataSection {
    /// Applies `data.root` to every root (empty: `data.root` itself; relative: under it) and
    /// clears it; without `data.root`, every root must be given.
    fn resolve_roots(&mut self) -> Result<()> {
        let base = self.root.take();
        if base.as_ref().is_some_and(|b| b.as_os_str().is_empty()) {
            fail!(Config["data.root"]; "data.root is empty: name the dataset folder, or leave the key out");
        }
        let resolve = |root: &mut PathBuf, key: &str| -> Result<()> {
            match &base {
                Some(base) if root.as_os_str().is_empty() => *root = base.clone(),
                Some(base) if root.is_relative() => *root = base.join(&*root),
                Some(_) => {}
                None if root.as_os_str().is_empty() => {
                    fail!(Config[format!("{key}.root")]; "{key}.root is missing: give it, or a dataset root as data.root")
                }
                None => {}
            }
            Ok(())
        };
        for (k, source) in self.train.iter_mut().enumerate() {
            resolve(source.root_mut(), &format!("data.train[{k}]"))?;
        }
        if let Some(val) = &mut self.val {
            resolve(val.root_mut(), "data.val")?;
        }
        if let Some(test) = &mut self.test {
            resolve(test.root_mut(), "data.test")?;
        }
        if let Some(synth) = &mut self.synthesize {
            resolve(&mut synth.root, "data.synthesize")?;
        }
        Ok(())
    }
}

/// `[optim]`: Adam and the step schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimSection {
    /// Initial learning rate.
    pub lr: f64,
    /// Adam betas.
    pub betas: [f64; 2],
    /// Adam epsilon.
    pub eps: f64,
    /// Where epsilon enters Adam's update: `tensorflow` (the official code's optimiser, default)
    /// or `pytorch` (epsilon on the bias-corrected `sqrt(v_hat)`).
    pub adam_form: AdamForm,
    /// Which Adam runs: `auto` (default: the fused host Adam on the CPU backends, the device
    /// Adam on the others), `host` or `device`. Both compute the same update and save the same
    /// state.
    pub optimizer: Placement,
    /// The schedule: `step` (default: the rate times `lr_decay_rate` every `lr_decay_steps`)
    /// or `warmup_cosine` (`warmup_steps` of linear warm-up from `lr * warmup_factor`, then
    /// cosine decay to 0 at `cosine_steps`).
    pub schedule: ScheduleKind,
    /// Steps between learning-rate decays (0: a constant rate, as in `[iterative]`).
    pub lr_decay_steps: usize,
    /// Factor of each decay.
    pub lr_decay_rate: f64,
    /// Learning-rate floor.
    pub lr_floor: f64,
    /// Warm-up steps of `warmup_cosine` (VI-Net: 2,000).
    pub warmup_steps: usize,
    /// The first step's fraction of `lr` under `warmup_cosine` (VI-Net: 0.001).
    pub warmup_factor: f64,
    /// The step `warmup_cosine` reaches 0 at (0: `max_steps`; VI-Net: 200,000).
    pub cosine_steps: usize,
    /// Training steps.
    pub max_steps: usize,
    /// `huber` (official) or `l2` (the paper's equations).
    pub loss: LossKind,
    /// Huber's threshold between its quadratic and linear parts (the official 1; unused by
    /// `l2`).
    pub huber_delta: f64,
    /// Weight of the implicit loss.
    pub lambda_implicit: f64,
    /// Seed of initialisation and data order.
    pub seed: u64,
}

impl Default for OptimSection {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            betas: dualpose_model::optim::DEFAULT_BETAS,
            eps: dualpose_model::optim::DEFAULT_EPSILON,
            adam_form: AdamForm::TensorFlow,
            optimizer: Placement::Auto,
            schedule: ScheduleKind::Step,
            lr_decay_steps: 50_000,
            lr_decay_rate: 0.5,
            lr_floor: 1e-6,
            warmup_steps: 2000,
            warmup_factor: 0.001,
            cosine_steps: 0,
            max_steps: 300_000,
            loss: LossKind::Huber,
            huber_delta: 1.0,
            lambda_implicit: 10.0,
            seed: 0,
        }
    }
}

impl OptimSection {
    /// The training loss: `optim.loss` with its `optim.huber_delta`.
    pub fn training_loss(&self) -> Loss {
        Loss {
            kind: self.loss,
            huber_delta: self.huber_delta,
        }
    }

    /// Adam's settings and placement (the one conversion, used by every stage).
    pub fn adam(&self) -> (AdamSettings, Placement) {
        let settings = AdamSettings {
            beta_1: self.betas[0] as f32,
            beta_2: self.betas[1] as f32,
            epsilon: self.eps as f32,
            form: self.adam_form,
        };
        (settings, self.optimizer)
    }
}

/// `[train]`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainSection {
    /// Data-parallel training over these device indices of the chosen backend (`dualpose train
    /// --devices` overrides it; empty: the backend's one default device). An index may repeat:
    /// `[0, 0]` runs two replicas on one device. `data.batch_size` is the global batch, split
    /// evenly over the replicas.
    pub devices: Vec<usize>,
}

/// `[checkpoint]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointSection {
    /// Steps between checkpoints.
    pub every: usize,
    /// Checkpoints kept.
    pub keep: usize,
    /// Also keep the checkpoint of the lowest validation loss in `checkpoints/best/` (written
    /// whenever validation improves on it; needs `[data.val]` and `eval.every`).
    pub keep_best: bool,
}

impl Default for CheckpointSection {
    fn default() -> Self {
        Self {
            every: 5000,
            keep: 3,
            keep_best: true,
        }
    }
}

/// `[log]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogSection {
    /// Steps between log lines.
    pub every: usize,
    /// Whether to draw loss plots.
    pub plots: bool,
}

impl Default for LogSection {
    fn default() -> Self {
        Self {
            every: 50,
            plots: true,
        }
    }
}

/// `[eval]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalSection {
    /// Steps between validations during training (0 = never).
    pub every: usize,
    /// `legacy` or `fixed` 3D IoU.
    #[serde(with = "as_text")]
    pub iou_mode: IouMode,
}

impl Default for EvalSection {
    fn default() -> Self {
        Self {
            every: 0,
            iou_mode: IouMode::Legacy,
        }
    }
}

/// What a loaded second stage applies, when not what it was trained with.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StageOverrides {
    /// Iterations (`iterative.test_iterations`).
    pub iterations: Option<usize>,
    /// Points read per instance (`iterative.loss_points`, for checkpoints that do not record it).
    pub points: Option<usize>,
    /// Which checkpoint (`iterative.test_checkpoint`).
    pub checkpoint: StageCheckpoint,
}

/// Which second-stage checkpoint prediction applies (`iterative.test_checkpoint`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageCheckpoint {
    /// The one of the lowest validation ADD(-S) (`checkpoints/best/`), else the newest.
    #[default]
    Best,
    /// The newest.
    Last,
}

/// What the second stage's ADD is measured on (`iterative.loss_on`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LossPoints {
    /// The object's model points, posed by the ground truth (DenseFusion).
    #[default]
    Model,
    /// The observed points, whose object coordinates follow from the ground truth.
    Observed,
}

/// `[iterative]`: the second-stage residual refiner (DualPoseNet (Iterative)). With `enabled`,
/// the first stage trains steps `0..start` and the second, with the first frozen, steps
/// `start..optim.max_steps`; `dualpose eval --iterative` and `dualpose infer --iterative` then
/// apply it `iterations` times.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IterativeSection {
    /// Train the second stage.
    pub enabled: bool,
    /// Refinement iterations in training, and at test time unless `test_iterations` is set
    /// (DenseFusion trains with 2).
    pub iterations: usize,
    /// Refinement iterations at test time (`dualpose eval --iterative`), when not
    /// `iterations`: DenseFusion's LineMOD evaluation applies its refiner 4 times, its YCB-Video
    /// evaluation 2 times.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_iterations: Option<usize>,
    /// The first-stage step at which the second stage takes over.
    pub start: usize,
    /// Widths of the per-point layers.
    pub point_widths: Vec<usize>,
    /// Widths of the layers after pooling.
    pub head_widths: Vec<usize>,
    /// Learning rate (constant, halved every `lr_decay_steps` second-stage steps when that is
    /// not 0).
    pub lr: f64,
    /// Halve the learning rate every this many second-stage steps (0: constant).
    pub lr_decay_steps: usize,
    /// Points per instance the refiner reads in training (the first of the cached points),
    /// and in the loss when `loss_on = "observed"`.
    pub loss_points: usize,
    /// What the ADD of the loss is measured on: `"model"`, the object's model points
    /// (DenseFusion's loss: a residual that differs by a symmetry costs nothing under ADD-S; the
    /// instance-level caches hold them), or `"observed"`, the observed points, whose true object
    /// coordinates follow from the ground truth (also for NOCS sources, which have no models).
    pub loss_on: LossPoints,
    /// In training, the first stage's rotation estimate is turned by a random angle up to this
    /// many degrees (about a random axis) before the first iteration (0: as estimated).
    pub perturb_degrees: f64,
    /// In training, the first stage's translation estimate is shifted by up to this fraction of
    /// the estimated box diagonal along each axis (0: as estimated).
    pub perturb_translation: f64,
    /// DenseFusion's `refine_margin`, in metres (0: off): the second stage takes over at the
    /// first validation (every `eval.every` steps) whose mean ADD(-S) of the first stage's pose
    /// over `[data.val]` is below it, if that comes before `start`. Needs `[data.val]` and
    /// instance-level sources.
    pub start_margin: f64,
    /// Which second-stage checkpoint `dualpose eval --iterative` and `dualpose infer
    /// --iterative` apply: `"best"`, the one of the lowest validation ADD(-S) (kept in
    /// `iterative/checkpoints/best/` when `[data.val]` is set; the newest where there is none),
    /// or `"last"`, the newest.
    pub test_checkpoint: StageCheckpoint,
}

impl IterativeSection {
    /// What `dualpose eval --iterative` applies: `test_iterations` (else `iterations`) times,
    /// on `loss_points` points per instance where the checkpoint does not record its count,
    /// from the `test_checkpoint` checkpoint.
    pub fn test_overrides(&self) -> StageOverrides {
        StageOverrides {
            iterations: Some(self.test_iterations.unwrap_or(self.iterations)),
            points: Some(self.loss_points),
            checkpoint: self.test_checkpoint,
        }
    }
}

impl Default for IterativeSection {
    fn default() -> Self {
        Self {
            enabled: false,
            iterations: 2,
            test_iterations: None,
            start: 0,
            point_widths: vec![64, 128, 256],
            head_widths: vec![256, 128],
            lr: 1e-4,
            lr_decay_steps: 0,
            loss_points: 256,
            loss_on: LossPoints::Model,
            perturb_degrees: 0.0,
            perturb_translation: 0.0,
            start_margin: 0.0,
            test_checkpoint: StageCheckpoint::Best,
        }
    }
}

/// Replaces the `[model]` table of a configuration by every field of the network it names (its
/// preset, variant and overrides resolved), so that `[model]` deserializes into
/// [`DualPoseNetConfig`]; an unknown key or invalid value is an error naming it.
fn resolve_model_section(table: &mut toml::Table) -> Result<()> {
    let model = match table.get("model") {
        None => toml::Table::new(),
        Some(toml::Value::Table(model)) => model.clone(),
        Some(other) => fail!(Config["model"]; "[model] must be a table, not {other}"),
    };
    let resolved = resolve_model(&model)?;
    let as_table = toml::Table::try_from(&resolved)
        .map_err(|e| TrainError::config("model", format!("model section as TOML: {e}")))?;
    table.insert("model".into(), toml::Value::Table(as_table));
    Ok(())
}

/// The network of a `[model]` table: its `kind`, its preset, for DualPoseNet its variant, then
/// its other keys.
fn resolve_model(model: &toml::Table) -> Result<ModelConfig> {
    match model.get("kind").map(|v| v.as_str()) {
        None | Some(Some("dualposenet")) => {
            resolve_dualposenet(model).map(ModelConfig::DualPoseNet)
        }
        Some(Some("vinet")) => resolve_vinet(model).map(ModelConfig::VINet),
        Some(_) => fail!(Config["model.kind"];
            "model.kind = {}: expected one of {}",
            model.get("kind").map(|v| v.to_string()).unwrap_or_default(),
            ModelConfig::KINDS.join(", ")
        ),
    }
}

/// VI-Net's `[model]`: a preset (`paper`, `small`), then any [`VINetConfig`] field.
fn resolve_vinet(model: &toml::Table) -> Result<VINetConfig> {
    let preset = model.get("preset").map_or(Some("paper"), |v| v.as_str());
    let Some(base) = preset.and_then(VINetConfig::preset) else {
        fail!(Config["model.preset"];
            "model.preset = {}: expected one of {} for kind = \"vinet\"",
            model.get("preset").map(|v| v.to_string()).unwrap_or_default(),
            VINetConfig::PRESETS.join(", ")
        )
    };
    let config: VINetConfig = override_fields(&base, model, &["kind", "preset"], "model")?;
    config
        .validate()
        .map_err(|e| TrainError::config("model", format!("[model]: {e}")))?;
    Ok(config)
}

/// `base` with the keys of `model` (other than `skip`) over its fields; an unknown key is an
/// error that lists the known ones.
fn override_fields<T>(base: &T, model: &toml::Table, skip: &[&str], section: &str) -> Result<T>
where
    T: Serialize + serde::de::DeserializeOwned,
{
    let mut fields = toml::Table::try_from(base)
        .map_err(|e| TrainError::config(section, format!("{section} preset as TOML: {e}")))?;
    for (key, value) in model {
        if skip.contains(&key.as_str()) {
            continue;
        }
        if !fields.contains_key(key) {
            let mut known: Vec<&str> = fields.keys().map(String::as_str).collect();
            known.sort();
            fail!(Config[format!("{section}.{key}")];
                "unknown key {section}.{key}; known: {}, {}",
                skip.join(", "),
                known.join(", ")
            );
        }
        fields.insert(key.clone(), value.clone());
    }
    toml::Value::Table(fields)
        .try_into()
        .map_err(|e| TrainError::config(section, format!("invalid value in [{section}]: {e}")))
}

/// Replaces `[vinet.ts]`'s `preset` and network keys by the whole network (`network`), as
/// [`resolve_model_section`] does for `[model]`; a section already resolved keeps its network.
fn resolve_ts_section(table: &mut toml::Table) -> Result<()> {
    let Some(toml::Value::Table(vinet)) = table.get_mut("vinet") else {
        return Ok(());
    };
    let ts = match vinet.get("ts") {
        None => toml::Table::new(),
        Some(toml::Value::Table(ts)) => ts.clone(),
        Some(other) => fail!(Config["vinet.ts"]; "[vinet.ts] must be a table, not {other}"),
    };
    let mut section = toml::Table::new();
    let mut overrides = toml::Table::new();
    for (key, value) in &ts {
        match key.as_str() {
            "enabled" | "steps" | "preset" | "network" => {
                section.insert(key.clone(), value.clone())
            }
            _ => overrides.insert(key.clone(), value.clone()),
        };
    }
    let base = match (section.remove("network"), section.remove("preset")) {
        (Some(_), Some(_)) => {
            fail!(Config["vinet.ts"]; "[vinet.ts] has both a preset and a resolved network; keep one")
        }
        (Some(network), None) => network.try_into::<TsNetConfig>().map_err(|e| {
            TrainError::config("vinet.ts.network", format!("invalid vinet.ts.network: {e}"))
        })?,
        (None, preset) => {
            let name = preset.as_ref().map_or(Some("paper"), |v| v.as_str());
            name.and_then(TsNetConfig::preset).ok_or_else(|| {
                TrainError::config(
                    "vinet.ts.preset",
                    format!(
                        "vinet.ts.preset = {}: expected paper or small",
                        preset.map(|v| v.to_string()).unwrap_or_default()
                    ),
                )
            })?
        }
    };
    let network: TsNetConfig = override_fields(
        &base,
        &overrides,
        &["enabled", "steps", "preset"],
        "vinet.ts",
    )?;
    network
        .validate()
        .map_err(|e| TrainError::config("vinet.ts", format!("[vinet.ts]: {e}")))?;
    let as_table = toml::Table::try_from(&network)
        .map_err(|e| TrainError::config("vinet.ts", format!("vinet.ts network as TOML: {e}")))?;
    section.insert("network".into(), toml::Value::Table(as_table));
    vinet.insert("ts".into(), toml::Value::Table(section));
    Ok(())
}

/// DualPoseNet's `[model]`: its preset, then its variant, then its other keys.
fn resolve_dualposenet(model: &toml::Table) -> Result<DualPoseNetConfig> {
    let preset = match model.get("preset") {
        None => Some("paper"),
        Some(value) => value.as_str(),
    };
    let Some(mut base) = preset.and_then(DualPoseNetConfig::preset) else {
        let given = model.get("preset").map(|v| v.to_string());
        fail!(Config["model.preset"];
            "model.preset = {}: expected one of {}",
            given.unwrap_or_default(),
            DualPoseNetConfig::PRESETS.join(", ")
        )
    };
    match model.get("variant") {
        None => {}
        Some(value) => match value.as_str() {
            Some("full") => {}
            Some("no_implicit") => base.implicit = false,
            Some("early_fusion") => base.encoder = dualpose_model::EncoderVariant::EarlyFusion,
            Some("late_fusion") => base.encoder = dualpose_model::EncoderVariant::LateFusion,
            _ => fail!(Config["model.variant"];
                "model.variant = {value}: expected full, no_implicit, early_fusion or late_fusion"
            ),
        },
    }
    let config: DualPoseNetConfig =
        override_fields(&base, model, &["kind", "preset", "variant"], "model")?;
    config
        .plan()
        .map_err(|e| TrainError::config("model", format!("[model]: {e}")))?;
    Ok(config)
}

/// Applies `key=value` (dotted path; the value parsed as TOML, or taken as a string) to `table`.
pub fn apply_set(table: &mut toml::Table, assignment: &str) -> Result<()> {
    let Some((key, raw)) = assignment.split_once('=') else {
        fail!(Config["--set"]; "--set `{assignment}`: expected key=value");
    };
    let key = key.trim();
    let path: Vec<&str> = key.split('.').collect();
    if path.iter().any(|p| p.is_empty()) {
        fail!(Config["--set"]; "--set `{assignment}`: empty key segment");
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {}", raw.trim())) {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    let mut node = table;
    for (depth, segment) in path.iter().enumerate() {
        if depth == path.len() - 1 {
            node.insert((*segment).to_string(), value);
            return Ok(());
        }
        let entry = node
            .entry((*segment).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = match entry {
            toml::Value::Table(t) => t,
            toml::Value::Array(_) => {
                fail!(Config[key]; "--set `{key}`: `{segment}` is a list; set it whole, e.g. {segment}=[...]")
            }
            _ => fail!(Config[key]; "--set `{key}`: `{segment}` is not a table"),
        };
    }
    Ok(())
}

/// Gives every dataset section without a `kind` the default `nocs`, then checks each one alone
/// so that an error names its key (`data.train[1]`, `data.test`).
fn check_dataset_sections(table: &mut toml::Table) -> Result<()> {
    let Some(toml::Value::Table(data)) = table.get_mut("data") else {
        return Ok(());
    };
    let with_kind = |value: &mut toml::Value| {
        if let toml::Value::Table(t) = value {
            t.entry("kind")
                .or_insert_with(|| toml::Value::String("nocs".into()));
        }
    };
    if let Some(toml::Value::Array(train)) = data.get_mut("train") {
        for (k, source) in train.iter_mut().enumerate() {
            with_kind(source);
            source.clone().try_into::<SourceSection>().map_err(|e| {
                TrainError::config(
                    format!("data.train[{k}]"),
                    format!("data.train[{k}]: {}", e.message()),
                )
            })?;
        }
    }
    if let Some(val) = data.get_mut("val") {
        with_kind(val);
        val.clone()
            .try_into::<SourceSection>()
            .map_err(|e| TrainError::config("data.val", format!("data.val: {}", e.message())))?;
    }
    if let Some(test) = data.get_mut("test") {
        with_kind(test);
        test.clone()
            .try_into::<TestSection>()
            .map_err(|e| TrainError::config("data.test", format!("data.test: {}", e.message())))?;
    }
    Ok(())
}

impl Config {
    /// Reads `path`, applies the `--set` assignments, and validates.
    pub fn load(path: &Path, sets: &[String]) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the config {}", path.display()))?;
        Self::parse(&text, sets).with_context(|| format!("in the config {}", path.display()))
    }

    /// Parses TOML text with overrides and validates.
    pub fn parse(text: &str, sets: &[String]) -> Result<Self> {
        let mut table: toml::Table = toml::from_str(text)
            .map_err(|e| TrainError::config("", format!("invalid TOML: {e}")))?;
        for assignment in sets {
            apply_set(&mut table, assignment)?;
        }
        check_dataset_sections(&mut table)?;
        resolve_model_section(&mut table)?;
        resolve_ts_section(&mut table)?;
        let mut config: Config = table
            .try_into()
            .map_err(|e| TrainError::config("", format!("invalid configuration: {e}")))?;
        config.data.resolve_roots()?;
        config.validate()?;
        Ok(config)
    }

    /// Checks values and the model section.
    pub fn validate(&self) -> Result<()> {
        let d = &self.data;
        if d.batch_size == 0 {
            fail!(Config["data.batch_size"]; "data.batch_size must be at least 1");
        }
        if d.shard_records == 0 {
            fail!(Config["data.shard_records"]; "data.shard_records must be at least 1");
        }
        if !d.shares.is_empty() {
            let total: f64 = d.shares.iter().sum();
            let positive = d.shares.iter().all(|s| s.is_finite() && *s > 0.0);
            if d.shares.len() != d.train.len() || !positive || (total - 1.0).abs() > 1e-6 {
                fail!(Config["data.shares"];
                    "data.shares = {:?}: one positive share per [[data.train]] source ({} of them), summing to 1",
                    d.shares,
                    d.train.len()
                );
            }
        }
        if let Err(message) = d.max_skipped.validate() {
            fail!(Config["data.max_skipped"]; "{message}");
        }
        if d.synthesize.as_ref().is_some_and(|s| s.images == 0) {
            fail!(Config["data.synthesize.images"]; "data.synthesize.images must be at least 1");
        }
        let replicas = self.train.devices.len();
        if replicas > 1 && !d.batch_size.is_multiple_of(replicas) {
            fail!(Config["data.batch_size"];
                "data.batch_size = {} does not split evenly over the {replicas} devices of train.devices",
                d.batch_size
            );
        }
        if [d.augment.point_jitter, d.augment.colour_jitter]
            .iter()
            .any(|v| !v.is_finite() || *v < 0.0)
        {
            fail!(Config["data.augment"]; "data.augment values must be >= 0");
        }
        let o = &self.optim;
        let positive = [
            ("optim.lr", o.lr),
            ("optim.eps", o.eps),
            ("optim.lr_decay_rate", o.lr_decay_rate),
            ("optim.huber_delta", o.huber_delta),
        ];
        for (key, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                fail!(Config[key]; "{key} = {v} must be a positive number");
            }
        }
        if !(o.lr_floor.is_finite() && o.lr_floor >= 0.0)
            || o.betas.iter().any(|b| !(0.0..1.0).contains(b))
        {
            fail!(Config["optim"]; "optim.lr_floor must be >= 0 and optim.betas in [0, 1)");
        }
        if !(o.warmup_factor.is_finite() && (0.0..=1.0).contains(&o.warmup_factor)) {
            fail!(Config["optim.warmup_factor"]; "optim.warmup_factor = {} must be in [0, 1]", o.warmup_factor);
        }
        if !(o.lambda_implicit.is_finite() && o.lambda_implicit >= 0.0) {
            fail!(Config["optim.lambda_implicit"]; "optim.lambda_implicit must be >= 0");
        }
        if self.checkpoint.every == 0 || self.checkpoint.keep == 0 {
            fail!(Config["checkpoint"]; "checkpoint.every and checkpoint.keep must be at least 1");
        }
        if self.log.every == 0 {
            fail!(Config["log.every"]; "log.every must be at least 1");
        }
        self.validate_vinet()?;
        self.validate_iterative()
    }

    /// Checks `[vinet]`, and that VI-Net trains on NOCS sources without a second stage.
    fn validate_vinet(&self) -> Result<()> {
        let v = &self.vinet;
        if v.points == 0 {
            fail!(Config["vinet.points"]; "vinet.points must be at least 1");
        }
        let [low, high] = v.scale_noise;
        let non_negative = |x: f64| x.is_finite() && x >= 0.0;
        let valid = non_negative(v.viewpoint_weight)
            && non_negative(v.translation_noise)
            && (0.0..=180.0).contains(&v.rotation_degrees)
            && low.is_finite()
            && high.is_finite()
            && 0.0 < low
            && low <= high;
        if !valid {
            fail!(Config["vinet"];
                "[vinet]: viewpoint_weight and translation_noise must be >= 0, rotation_degrees in [0, 180], scale_noise = [low, high] with 0 < low <= high"
            );
        }
        if let ModelConfig::VINet(_) = self.model {
            let first = v.ts.network.centres.first().copied().unwrap_or(0);
            if v.ts.enabled && v.points < first {
                fail!(Config["vinet.points"];
                    "vinet.points = {} is fewer than the {first} centres of the translation-and-size network's first level (vinet.ts.centres)",
                    v.points
                );
            }
            if self.iterative.enabled {
                fail!(Config["iterative.enabled"]; "[iterative] is DualPoseNet's second stage: disable it for [model] kind = \"vinet\"");
            }
            if self
                .data
                .train
                .iter()
                .any(|s| !matches!(s, SourceSection::Nocs(_)))
            {
                fail!(Config["model.kind"]; "[model] kind = \"vinet\" trains on NOCS sources (category level) only");
            }
        }
        Ok(())
    }

    /// Checks `[iterative]` (only when enabled).
    fn validate_iterative(&self) -> Result<()> {
        let it = &self.iterative;
        if !it.enabled {
            return Ok(());
        }
        if it.start == 0 || it.start >= self.optim.max_steps {
            fail!(Config["iterative.start"];
                "iterative.start = {} must be a first-stage step between 1 and optim.max_steps - 1 ({}): the first stage trains steps 0..start, the second start..max_steps",
                it.start,
                self.optim.max_steps.saturating_sub(1)
            );
        }
        for (key, value, most) in [
            ("perturb_degrees", it.perturb_degrees, 180.0),
            ("perturb_translation", it.perturb_translation, 1.0),
        ] {
            if !(0.0..=most).contains(&value) {
                fail!(Config[format!("iterative.{key}")]; "iterative.{key} = {value} must be between 0 and {most}");
            }
        }
        if !(it.start_margin >= 0.0 && it.start_margin.is_finite()) {
            fail!(Config["iterative.start_margin"]; "iterative.start_margin = {} must be a distance in metres, 0 or more", it.start_margin);
        }
        if it.start_margin > 0.0 && self.data.val.is_none() {
            fail!(Config["iterative.start_margin"]; "iterative.start_margin = {} starts the second stage by the validation ADD, and the configuration has no [data.val]", it.start_margin);
        }
        if it.iterations == 0 || it.loss_points == 0 || it.test_iterations == Some(0) {
            fail!(Config["iterative"]; "iterative.iterations, iterative.test_iterations and iterative.loss_points must be at least 1");
        }
        if !(it.lr > 0.0 && it.lr.is_finite()) {
            fail!(Config["iterative.lr"]; "iterative.lr = {} must be a positive number", it.lr);
        }
        self.iterative_config()?;
        Ok(())
    }

    /// The steps the first stage trains: `iterative.start` with the second stage enabled,
    /// else `optim.max_steps`.
    pub fn first_stage_steps(&self) -> usize {
        if self.iterative.enabled {
            self.iterative.start
        } else {
            self.optim.max_steps
        }
    }

    /// The second stage's network configuration (its feature width is the first stage's).
    pub fn iterative_config(&self) -> Result<ResidualRefinerConfig> {
        let config = ResidualRefinerConfig {
            feature_dim: self.model_config()?.feature_dim(),
            point_widths: self.iterative.point_widths.clone(),
            head_widths: self.iterative.head_widths.clone(),
        };
        config
            .check()
            .map_err(|e| TrainError::config("iterative", format!("[iterative]: {e}")))?;
        Ok(config)
    }

    /// The network configuration: `model.preset` (`paper` or `small`, default paper), then
    /// `model.variant` (`full`, `no_implicit`, `early_fusion`, `late_fusion`), then any
    /// `DualPoseNetConfig` field.
    ///
    /// For another `[model] kind` an error: the caller handles DualPoseNet only.
    pub fn model_config(&self) -> Result<DualPoseNetConfig> {
        match &self.model {
            ModelConfig::DualPoseNet(config) => Ok(config.clone()),
            other => fail!(Config["model.kind"];
                "[model] kind = \"{}\": this handles DualPoseNet (kind = \"dualposenet\") only",
                other.kind()
            ),
        }
    }

    /// The grid and points per record of the caches the model trains on: DualPoseNet's
    /// `model.grid` and `model.n_points`, VI-Net's grid and `vinet.points`.
    pub fn cache_shape(&self) -> (usize, usize) {
        match &self.model {
            ModelConfig::DualPoseNet(m) => (m.grid, m.n_points),
            ModelConfig::VINet(m) => (m.grid, self.vinet.points),
        }
    }

    /// The resolved configuration as TOML (the model section expanded to every field).
    pub fn resolved_toml(&self) -> Result<String> {
        toml::to_string_pretty(self)
            .map_err(|e| TrainError::config("", format!("writing the resolved configuration: {e}")))
    }

    /// Threads for preparation.
    pub fn workers(&self) -> usize {
        if self.data.workers == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            self.data.workers
        }
    }

    /// The outlier-filtered inference settings of `[infer]`.
    pub fn infer_config(&self) -> InferConfig {
        self.infer
    }

    /// The refinement settings of `[refine]` for the checkpoint `dir`, with the loss it was
    /// trained with ([`crate::checkpoint::training_loss`]; this configuration's `optim.loss`
    /// when the checkpoint has no run folder `config.toml`).
    pub fn checkpoint_refine_config(&self, dir: &Path) -> Result<RefineConfig> {
        let loss = crate::checkpoint::training_loss(dir, self.optim.training_loss())?;
        Ok(self.refine_config(loss))
    }

    /// The refinement settings of `[refine]`, with `loss` (a checkpoint's training loss).
    pub fn refine_config(&self, loss: Loss) -> RefineConfig {
        RefineConfig {
            loss,
            ..self.refine
        }
    }
}

#[cfg(test)]
mod tests;
