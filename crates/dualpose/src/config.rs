//! The TOML configuration of training, preparation, evaluation and inference, with `--set`
//! overrides. Unknown keys and invalid values are errors that name the key and the file.
//! Relative paths are relative to the working directory.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use dualpose_data::loader::Augment;
use dualpose_data::nocs::Style;
use dualpose_data::prepare::PoseSource;
use dualpose_model::DualPoseNetConfig;
use serde::{Deserialize, Serialize};

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Datasets, caches and batching.
    #[serde(default)]
    pub data: DataSection,
    /// The network: a preset plus any `DualPoseNetConfig` field.
    #[serde(default)]
    pub model: toml::Table,
    /// Optimisation.
    #[serde(default)]
    pub optim: OptimSection,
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
    pub refine: RefineSection,
    /// Inference.
    #[serde(default)]
    pub infer: InferSection,
}

/// One dataset split: a data root, its conventions and an image list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSection {
    /// `nocs` (CAMERA, REAL275, synthetic; default), `ycb` or `linemod`.
    #[serde(default = "default_kind")]
    pub kind: String,
    /// NOCS: the folder holding `CAMERA/` or `Real/` and `obj_models/`; YCB: the YCB_Video_Dataset
    /// folder; LineMOD: `Linemod_preprocessed`. Defaults to `data.root`; a relative root is taken
    /// under `data.root` when that is set.
    #[serde(default)]
    pub root: PathBuf,
    /// NOCS: `camera` or `real`.
    #[serde(with = "style_serde", default = "default_style")]
    pub style: Style,
    /// NOCS: image list relative to `<root>/CAMERA` or `<root>/Real` (`train_list.txt`); YCB:
    /// list of frame prefixes relative to the root; LineMOD: `train` or `test` (each object's
    /// `<split>.txt`).
    pub list: String,
    /// YCB: `classes.txt` relative to the root.
    #[serde(default = "default_classes")]
    pub classes: PathBuf,
    /// YCB: folder of `<class>/points.xyz` relative to the root.
    #[serde(default = "default_models")]
    pub models: PathBuf,
    /// LineMOD: object ids (default: the 13 evaluated objects).
    #[serde(default)]
    pub objects: Vec<u32>,
    /// Ground-truth pose source: `coord` (official RANSAC-Umeyama) or `labels` (`_label.pkl`).
    #[serde(default = "default_pose_source")]
    pub pose_source: PoseSource,
    /// CAMERA only: read `camera_full_depths/<image>_composed.png` (objects over the real
    /// background, as DPDN and IST-Net train) instead of the object-only depth.
    #[serde(default)]
    pub composed_depth: bool,
}

fn default_kind() -> String {
    "nocs".into()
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

mod style_serde {
    use dualpose_data::nocs::Style;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(style: &Style, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&style.to_string())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Style, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// The test split: NOCS frames and a folder of detection pickles (DualPoseNet's segmentation
/// results, SPD's Mask R-CNN results or the generator's), whose `image_path` names each frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TestSection {
    /// `nocs` (default), `ycb` or `linemod`.
    #[serde(default = "default_kind")]
    pub kind: String,
    /// NOCS: the folder the `image_path`s (without their leading `data/`) are relative to; YCB:
    /// YCB_Video_Dataset; LineMOD: Linemod_preprocessed. Defaults to `data.root`, as a source's.
    #[serde(default)]
    pub root: PathBuf,
    /// NOCS: `camera` or `real` (intrinsics and depth encoding).
    #[serde(with = "style_serde", default = "default_style")]
    pub style: Style,
    /// NOCS: folder of the detection pickles, relative to `root`.
    #[serde(default)]
    pub detections: PathBuf,
    /// YCB: frame list relative to the root (`image_sets/keyframe.txt`); LineMOD: `test`.
    #[serde(default)]
    pub list: String,
    /// YCB: `classes.txt` relative to the root.
    #[serde(default = "default_classes")]
    pub classes: PathBuf,
    /// YCB: folder of `<class>/points.xyz`.
    #[serde(default = "default_models")]
    pub models: PathBuf,
    /// LineMOD: object ids (default: the 13).
    #[serde(default)]
    pub objects: Vec<u32>,
    /// LineMOD: use the SegNet masks (`segnet_results/`) instead of the ground-truth masks.
    #[serde(default)]
    pub segnet: bool,
    /// YCB: folder of PoseCNN's results (`YCB_Video_toolbox/results_PoseCNN_RSS2018`, one
    /// `NNNNNN.mat` per keyframe by list position) relative to the root; when set, masks come from
    /// PoseCNN's segmentation, as DenseFusion and DualPoseNet evaluate, and an object whose class
    /// PoseCNN did not detect is a miss. Empty (default): the ground-truth label images.
    #[serde(default)]
    pub posecnn: PathBuf,
}

/// A synthetic dataset to generate when its folder has no `synth.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthesizeSection {
    /// Output folder (the sources' `root`). Defaults to `data.root`, as a source's.
    #[serde(default)]
    pub root: PathBuf,
    /// `camera` or `real`.
    #[serde(with = "style_serde")]
    pub style: Style,
    /// Images over all splits.
    pub images: usize,
    /// Seed.
    #[serde(default)]
    pub seed: u64,
    /// Camera views per scene (default 10).
    #[serde(default)]
    pub views_per_scene: Option<usize>,
    /// Training shape instances per class (default 6).
    #[serde(default)]
    pub train_models: Option<usize>,
    /// Unseen test shape instances per class (default 2).
    #[serde(default)]
    pub test_models: Option<usize>,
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
    pub synthesize: Option<SynthesizeSection>,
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
        }
    }
}

impl DataSection {
    /// Applies `data.root` to every root (empty: `data.root` itself; relative: under it) and
    /// clears it; without `data.root`, every root must be given.
    fn resolve_roots(&mut self) -> Result<()> {
        let base = self.root.take();
        if base.as_ref().is_some_and(|b| b.as_os_str().is_empty()) {
            bail!("data.root is empty: name the dataset folder, or leave the key out");
        }
        let resolve = |root: &mut PathBuf, key: &str| -> Result<()> {
            match &base {
                Some(base) if root.as_os_str().is_empty() => *root = base.clone(),
                Some(base) if root.is_relative() => *root = base.join(&*root),
                Some(_) => {}
                None if root.as_os_str().is_empty() => {
                    bail!("{key}.root is missing: give it, or a dataset root as data.root")
                }
                None => {}
            }
            Ok(())
        };
        for (k, source) in self.train.iter_mut().enumerate() {
            resolve(&mut source.root, &format!("data.train[{k}]"))?;
        }
        if let Some(val) = &mut self.val {
            resolve(&mut val.root, "data.val")?;
        }
        if let Some(test) = &mut self.test {
            resolve(&mut test.root, "data.test")?;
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
    /// Steps between learning-rate decays.
    pub lr_decay_steps: usize,
    /// Factor of each decay.
    pub lr_decay_rate: f64,
    /// Learning-rate floor.
    pub lr_floor: f64,
    /// Training steps.
    pub max_steps: usize,
    /// `huber` (official) or `l2` (the paper's equations).
    pub loss: String,
    /// Weight of the implicit loss.
    pub lambda_implicit: f64,
    /// Seed of initialisation and data order.
    pub seed: u64,
}

impl Default for OptimSection {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            betas: [0.9, 0.999],
            eps: 1e-8,
            lr_decay_steps: 50_000,
            lr_decay_rate: 0.5,
            lr_floor: 1e-6,
            max_steps: 300_000,
            loss: "huber".into(),
            lambda_implicit: 10.0,
            seed: 0,
        }
    }
}

/// `[checkpoint]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointSection {
    /// Steps between checkpoints.
    pub every: usize,
    /// Checkpoints kept.
    pub keep: usize,
}

impl Default for CheckpointSection {
    fn default() -> Self {
        Self {
            every: 5000,
            keep: 3,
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
    pub iou_mode: String,
}

impl Default for EvalSection {
    fn default() -> Self {
        Self {
            every: 0,
            iou_mode: "legacy".into(),
        }
    }
}

/// `[refine]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineSection {
    /// Learning rate.
    pub lr: f64,
    /// Stop when the consistency loss falls below this.
    pub epsilon: f64,
    /// Iterations at most.
    pub max_iters: usize,
}

impl Default for RefineSection {
    fn default() -> Self {
        Self {
            lr: 1e-6,
            epsilon: 5e-5,
            max_iters: 50,
        }
    }
}

/// `[infer]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InferSection {
    /// Passes of the outlier-filtered inference.
    pub passes: usize,
    /// Canonical radius of the filter.
    pub filter_radius: f64,
    /// Points needed to filter.
    pub min_points: usize,
}

impl Default for InferSection {
    fn default() -> Self {
        Self {
            passes: 3,
            filter_radius: 0.6,
            min_points: 32,
        }
    }
}

/// Applies `key=value` (dotted path; the value parsed as TOML, or taken as a string) to `table`.
pub fn apply_set(table: &mut toml::Table, assignment: &str) -> Result<()> {
    let Some((key, raw)) = assignment.split_once('=') else {
        bail!("--set `{assignment}`: expected key=value");
    };
    let key = key.trim();
    let path: Vec<&str> = key.split('.').collect();
    if path.iter().any(|p| p.is_empty()) {
        bail!("--set `{assignment}`: empty key segment");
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
                bail!("--set `{key}`: `{segment}` is a list; set it whole, e.g. {segment}=[...]")
            }
            _ => bail!("--set `{key}`: `{segment}` is not a table"),
        };
    }
    Ok(())
}

/// The `--config FILE` and repeatable `--set key=value` options shared by the commands that read
/// a configuration.
#[derive(Debug, clap::Args)]
pub struct ConfigArgs {
    /// The TOML configuration.
    #[arg(long)]
    pub config: PathBuf,
    /// Override a configuration value (repeatable), e.g. `--set optim.max_steps=20`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigArgs {
    /// Loads the configuration with the overrides.
    pub fn load(&self) -> Result<Config> {
        Config::load(&self.config, &self.set)
    }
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
        let mut table: toml::Table = toml::from_str(text).context("invalid TOML")?;
        for assignment in sets {
            apply_set(&mut table, assignment)?;
        }
        let mut config: Config = table.try_into().context("invalid configuration")?;
        config.data.resolve_roots()?;
        config.validate()?;
        Ok(config)
    }

    /// Checks values and the model section.
    pub fn validate(&self) -> Result<()> {
        let d = &self.data;
        for (k, source) in d.train.iter().chain(d.val.iter()).enumerate() {
            if !matches!(source.kind.as_str(), "nocs" | "ycb" | "linemod") {
                bail!(
                    "data source {k}: kind = `{}`: expected nocs, ycb or linemod",
                    source.kind
                );
            }
            if source.kind == "linemod" && !matches!(source.list.as_str(), "train" | "test") {
                bail!(
                    "data source {k}: a LineMOD list is `train` or `test`, not `{}`",
                    source.list
                );
            }
        }
        if let Some(t) = &d.test {
            match t.kind.as_str() {
                "nocs" if t.detections.as_os_str().is_empty() => {
                    bail!("data.test.detections is required for a NOCS test split")
                }
                "nocs" => {}
                "ycb" | "linemod" if t.list.is_empty() => {
                    bail!("data.test.list is required for a {} test split", t.kind)
                }
                "ycb" | "linemod" => {}
                other => bail!("data.test.kind = `{other}`: expected nocs, ycb or linemod"),
            }
            if t.kind != "ycb" && !t.posecnn.as_os_str().is_empty() {
                bail!(
                    "data.test.posecnn is for YCB-Video test splits, not `{}`",
                    t.kind
                );
            }
            if t.kind != "linemod" && t.segnet {
                bail!(
                    "data.test.segnet is for LineMOD test splits, not `{}`",
                    t.kind
                );
            }
        }
        if d.batch_size == 0 {
            bail!("data.batch_size must be at least 1");
        }
        if d.shard_records == 0 {
            bail!("data.shard_records must be at least 1");
        }
        if [d.augment.point_jitter, d.augment.colour_jitter]
            .iter()
            .any(|v| !v.is_finite() || *v < 0.0)
        {
            bail!("data.augment values must be >= 0");
        }
        let o = &self.optim;
        let positive = [
            ("optim.lr", o.lr),
            ("optim.eps", o.eps),
            ("optim.lr_decay_rate", o.lr_decay_rate),
        ];
        for (key, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                bail!("{key} = {v} must be a positive number");
            }
        }
        if !(o.lr_floor.is_finite() && o.lr_floor >= 0.0)
            || o.betas.iter().any(|b| !(0.0..1.0).contains(b))
        {
            bail!("optim.lr_floor must be >= 0 and optim.betas in [0, 1)");
        }
        if o.lr_decay_steps == 0 {
            bail!("optim.lr_decay_steps must be at least 1");
        }
        if !(o.lambda_implicit.is_finite() && o.lambda_implicit >= 0.0) {
            bail!("optim.lambda_implicit must be >= 0");
        }
        if !matches!(o.loss.as_str(), "huber" | "l2") {
            bail!("optim.loss = `{}`: expected huber or l2", o.loss);
        }
        if !matches!(self.eval.iou_mode.as_str(), "legacy" | "fixed") {
            bail!(
                "eval.iou_mode = `{}`: expected legacy or fixed",
                self.eval.iou_mode
            );
        }
        if self.checkpoint.every == 0 || self.checkpoint.keep == 0 {
            bail!("checkpoint.every and checkpoint.keep must be at least 1");
        }
        if self.log.every == 0 {
            bail!("log.every must be at least 1");
        }
        self.model_config()?;
        Ok(())
    }

    /// The network configuration: `model.preset` (`paper` or `small`, default paper), then
    /// `model.variant` (`full`, `no_implicit`, `early_fusion`, `late_fusion`), then any
    /// `DualPoseNetConfig` field.
    pub fn model_config(&self) -> Result<DualPoseNetConfig> {
        let mut base = match self.model.get("preset").map(|v| v.as_str()) {
            None | Some(Some("paper")) => DualPoseNetConfig::paper(),
            Some(Some("small")) => DualPoseNetConfig::small(),
            Some(other) => bail!("model.preset = {other:?}: expected \"paper\" or \"small\""),
        };
        match self.model.get("variant").map(|v| v.as_str()) {
            None | Some(Some("full")) => {}
            Some(Some("no_implicit")) => base.implicit = false,
            Some(Some("early_fusion")) => {
                base.encoder = dualpose_model::EncoderVariant::EarlyFusion
            }
            Some(Some("late_fusion")) => base.encoder = dualpose_model::EncoderVariant::LateFusion,
            Some(other) => bail!(
                "model.variant = {other:?}: expected full, no_implicit, early_fusion or late_fusion"
            ),
        }
        let mut json = serde_json::to_value(&base).context("serialising the model preset")?;
        let fields = json
            .as_object_mut()
            .context("the model configuration is not a table")?;
        for (key, value) in &self.model {
            if key == "preset" || key == "variant" {
                continue;
            }
            if !fields.contains_key(key) {
                let mut known: Vec<&String> = fields.keys().collect();
                known.sort();
                bail!(
                    "unknown key model.{key}; known: preset, variant, {}",
                    known
                        .iter()
                        .map(|k| k.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
            let v = serde_json::to_value(value).with_context(|| format!("model.{key}"))?;
            fields.insert(key.clone(), v);
        }
        let config: DualPoseNetConfig =
            serde_json::from_value(json).context("invalid value in [model]")?;
        config.plan().map_err(|e| anyhow::anyhow!("[model]: {e}"))?;
        Ok(config)
    }

    /// The resolved configuration as TOML (the model section expanded to every field).
    pub fn resolved_toml(&self) -> Result<String> {
        let mut resolved = self.clone();
        let model = serde_json::to_value(self.model_config()?)?;
        resolved.model = toml::Table::try_from(model).context("model section as TOML")?;
        toml::to_string_pretty(&resolved).context("writing the resolved configuration")
    }

    /// Threads for preparation.
    pub fn workers(&self) -> usize {
        if self.data.workers == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            self.data.workers
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"
[data]
batch_size = 8
cache_dir = "c"

[[data.train]]
root = "data/synth"
style = "camera"
list = "train_list.txt"

[model]
preset = "small"
n_points = 32

[optim]
max_steps = 20
"#;

    fn err(text: &str, sets: &[&str]) -> String {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        format!("{:#}", Config::parse(text, &sets).unwrap_err())
    }

    #[test]
    fn parses_defaults_presets_and_overrides() {
        let c =
            Config::parse(BASE, &["optim.lr=0.001".into(), "data.batch_size=4".into()]).unwrap();
        assert_eq!(c.data.batch_size, 4);
        assert_eq!(c.optim.lr, 0.001);
        assert_eq!(c.optim.lr_decay_steps, 50_000);
        assert_eq!(c.data.train[0].pose_source, PoseSource::Coord);
        let m = c.model_config().unwrap();
        assert_eq!((m.grid, m.n_points), (32, 32));
        let paper = Config::parse("", &[]).unwrap().model_config().unwrap();
        assert_eq!(paper, DualPoseNetConfig::paper());
        let c = Config::parse(BASE, &["model.variant=no_implicit".into()]).unwrap();
        assert!(!c.model_config().unwrap().implicit);
        // --set of a new string value and of a nested new table.
        let c = Config::parse(BASE, &["eval.iou_mode=fixed".into()]).unwrap();
        assert_eq!(c.eval.iou_mode, "fixed");
        // The resolved TOML parses back to the same configuration.
        let resolved = c.resolved_toml().unwrap();
        let again = Config::parse(&resolved, &[]).unwrap();
        assert_eq!(again.model_config().unwrap(), c.model_config().unwrap());
        assert_eq!(again.optim, c.optim);
    }

    #[test]
    fn the_shipped_configs_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let c = Config::load(&path, &[])
                    .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                assert!(!c.data.train.is_empty(), "{}", path.display());
                seen += 1;
            }
        }
        assert_eq!(seen, 5);
        let real = Config::load(&dir.join("real275.toml"), &[]).unwrap();
        assert_eq!(real.data.train.len(), 2, "CAMERA + REAL");
        assert_eq!(real.model_config().unwrap(), DualPoseNetConfig::paper());
        assert!(
            err(
                BASE,
                &["data.train=[{root = \"r\", list = \"l\", kind = \"kitti\"}]"]
            )
            .contains("kind")
        );
    }

    #[test]
    fn data_root_is_the_default_and_the_base_of_relative_roots() {
        let text = "[data]\nroot = \"/mnt/nocs\"\n\n[[data.train]]\nlist = \"a.txt\"\n\n\
                    [[data.train]]\nroot = \"Real\"\nstyle = \"real\"\nlist = \"b.txt\"\n\n\
                    [[data.train]]\nroot = \"/elsewhere\"\nlist = \"c.txt\"\n\n\
                    [data.test]\ndetections = \"seg\"\n";
        let c = Config::parse(text, &[]).unwrap();
        let roots: Vec<&Path> = c.data.train.iter().map(|s| s.root.as_path()).collect();
        assert_eq!(
            roots,
            [
                Path::new("/mnt/nocs"),
                Path::new("/mnt/nocs/Real"),
                Path::new("/elsewhere")
            ]
        );
        assert_eq!(c.data.test.as_ref().unwrap().root, Path::new("/mnt/nocs"));
        // `--set data.root` moves the whole config; the resolved config names every root in full
        // and parses back to the same roots.
        let moved = Config::parse(text, &["data.root=/disk2".into()]).unwrap();
        assert_eq!(moved.data.train[1].root, Path::new("/disk2/Real"));
        let again = Config::parse(&moved.resolved_toml().unwrap(), &[]).unwrap();
        assert_eq!(again.data.train, moved.data.train);
        assert_eq!(again.data.root, None);
        // Without data.root every root is required, and the error names the source.
        assert!(
            err("[[data.train]]\nlist = \"a.txt\"\n", &[])
                .contains("data.train[0].root is missing")
        );
        assert!(err(text, &["data.root=\"\""]).contains("data.root is empty"));
    }

    #[test]
    fn every_rejection_names_the_key() {
        assert!(err(BASE, &["data.batchsize=3"]).contains("unknown field `batchsize`"));
        assert!(err(BASE, &["data.batch_size=0"]).contains("data.batch_size"));
        assert!(err(BASE, &["optim.lr=-1"]).contains("optim.lr"));
        assert!(err(BASE, &["optim.loss=cosine"]).contains("optim.loss"));
        assert!(err(BASE, &["model.widths=3"]).contains("unknown key model.widths"));
        assert!(err(BASE, &["model.preset=big"]).contains("model.preset"));
        assert!(err(BASE, &["model.grid=30"]).contains("[model]"));
        assert!(err(BASE, &["nonsense"]).contains("key=value"));
        assert!(err(BASE, &["checkpoint.keep=0"]).contains("checkpoint.keep"));
        assert!(err("[data]\nbatch_size = \"x\"", &[]).contains("batch_size"));
        assert!(
            err(
                "[[data.train]]\nroot = \"r\"\nstyle = \"fake\"\nlist = \"l\"",
                &[]
            )
            .contains("unknown style `fake`")
        );
        assert!(err("[data", &[]).contains("invalid TOML"));
        assert!(err("[weird]\n", &[]).contains("unknown field `weird`"));
        assert!(err(BASE, &["eval.iou_mode=strange"]).contains("eval.iou_mode"));
        let nocs_test = "data.test={root = \"r\", detections = \"d\", posecnn = \"p\"}";
        assert!(err(BASE, &[nocs_test]).contains("data.test.posecnn is for YCB-Video"));
        let ycb_test = "data.test={kind = \"ycb\", root = \"r\", list = \"k\", segnet = true}";
        assert!(err(BASE, &[ycb_test]).contains("data.test.segnet is for LineMOD"));
    }
}
