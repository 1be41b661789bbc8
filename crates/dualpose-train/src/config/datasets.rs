//! `[data]` and its dataset sections (`[[data.train]]`, `[data.val]`, `[data.test]`), each
//! tagged by `kind` and taking exactly its own keys.

use super::*;
use dualpose_geometry::datasets::Dataset;

/// Serde for the types that read and write themselves as text (`Style`, `IouMode`).
pub(super) mod as_text {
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
    /// The dataset the split belongs to.
    pub fn dataset(&self) -> Dataset {
        match self {
            Self::Nocs(_) => Dataset::Nocs,
            Self::Ycb(_) => Dataset::Ycb,
            Self::Linemod(_) => Dataset::Linemod,
        }
    }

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
    /// The dataset the split belongs to.
    pub fn dataset(&self) -> Dataset {
        match self {
            Self::Nocs(_) => Dataset::Nocs,
            Self::Ycb(_) => Dataset::Ycb,
            Self::Linemod(_) => Dataset::Linemod,
        }
    }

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
    pub(super) fn resolve_roots(&mut self) -> Result<()> {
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
