//! Evaluators: a checkpoint over the configuration's `[data.test]` split, writing results,
//! reports and a summary into an output folder.
//!
//! - `nocs`: NOCS-format splits (CAMERA25, REAL275, generated): one results pickle per image
//!   and variant, NOCS mAP and the combined metric.
//! - `instance`: YCB-Video and LineMOD: ADD-S AUC, ADD(-S) AUC, < 2 cm, ADD(-S) < 10 % d.
//!
//! A frame that cannot be read stops the evaluation (`data.on_error = "stop"`) or, with
//! `"skip"`, is listed in `unreadable.json` with its ground-truth objects scored as misses.

pub(crate) mod instance;

pub use instance::{InstanceEval, refuse_nocs_options};
pub(crate) mod nocs;
mod unreadable;

use std::fmt;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use dualpose_geometry::datasets::Level;

use crate::checkpoint;
use crate::config::{Config, TestSection};
use crate::error::{Context, Result, fail};
use crate::predict::LoadedModel;
use crate::progress::Progress;

/// A way of reading a pose, evaluated side by side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Variant {
    /// The explicit decoder.
    Explicit,
    /// Umeyama on the implicit decoder's canonical coordinates.
    Implicit,
    /// The explicit decoder after test-time refinement.
    Refined,
    /// The non-learned principal-axes baseline.
    Pca,
    /// The explicit pose after the second stage (DualPoseNet (Iterative)).
    Iterative,
    /// The refined pose after the second stage.
    RefinedIterative,
    /// VI-Net: a VI-Net checkpoint's own pose, or VI-Net's rotation with the evaluated
    /// DualPoseNet checkpoint's translation and size ([`EvalRequest::vinet`]).
    VINet,
}

impl Variant {
    /// The variant's folder and label.
    pub fn name(self) -> &'static str {
        match self {
            Self::Explicit => "explicit",
            Self::Implicit => "implicit",
            Self::Refined => "refined",
            Self::Pca => "pca",
            Self::Iterative => "iterative",
            Self::RefinedIterative => "refined+iterative",
            Self::VINet => "vinet",
        }
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A non-learned baseline evaluated next to the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Baseline {
    /// Centroid, principal axes and the extents along them.
    Pca,
}

/// What `dualpose eval` asks for (the default: the explicit pose of every image, into the run
/// folder's `eval/test`); with the `clap` feature, its command-line options.
#[derive(Debug, Clone, Default, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct EvalRequest {
    /// Refine each instance (the paper's refined learning of pose consistency).
    #[cfg_attr(feature = "clap", arg(long))]
    pub refine: bool,
    /// Report every variant side by side: explicit, implicit (Umeyama), and refined with
    /// `--refine` (NOCS splits).
    #[cfg_attr(feature = "clap", arg(long))]
    pub variants: bool,
    /// Also evaluate a non-learned baseline (NOCS splits).
    #[cfg_attr(feature = "clap", arg(long, value_enum))]
    pub baseline: Option<Baseline>,
    /// Recompute images whose result files exist (NOCS splits).
    #[cfg_attr(feature = "clap", arg(long))]
    pub overwrite: bool,
    /// Use the frames' ground-truth instance masks (`*_mask.png` with the classes of
    /// `*_meta.txt`, score 1) instead of the detections of the pickles (NOCS splits).
    #[cfg_attr(feature = "clap", arg(long))]
    pub gt_masks: bool,
    /// Apply the run's second stage (DualPoseNet (Iterative), `[iterative]` iterations): the
    /// `iterative` variant, and `refined+iterative` with `--refine` (YCB-Video and LineMOD
    /// splits).
    #[cfg_attr(feature = "clap", arg(long))]
    pub iterative: bool,
    /// A VI-Net run folder or checkpoint: its rotation on this checkpoint's translation and size
    /// is reported as the `vinet` variant (NOCS splits).
    #[cfg_attr(feature = "clap", arg(long, value_name = "RUN"))]
    pub vinet: Option<PathBuf>,
    /// Evaluate only the first N images (frames).
    #[cfg_attr(feature = "clap", arg(long = "images", value_name = "IMAGES"))]
    pub limit: Option<usize>,
    /// Output folder (default: `eval/test` in the checkpoint's run folder).
    #[cfg_attr(feature = "clap", arg(long))]
    pub out: Option<PathBuf>,
}

impl EvalRequest {
    /// The variants evaluated on a split of `level`, in report order. On category-level
    /// (NOCS) splits: the explicit pose (left out
    /// when only `refine` is asked), the implicit one with `variants` (and an implicit
    /// decoder), the refined one with `refine`, VI-Net's rotation with `vinet`, and the PCA
    /// baseline. On instance-level splits:
    /// the explicit pose, the refined one with `refine`, the second stage's with `iterative`, and
    /// `refined+iterative` with both.
    pub fn variants(&self, level: Level, has_implicit: bool) -> Vec<Variant> {
        if level == Level::Instance {
            let mut variants = vec![Variant::Explicit];
            if self.refine {
                variants.push(Variant::Refined);
            }
            if self.iterative {
                variants.push(Variant::Iterative);
            }
            if self.refine && self.iterative {
                variants.push(Variant::RefinedIterative);
            }
            return variants;
        }
        let mut variants = Vec::new();
        if self.variants || !self.refine {
            variants.push(Variant::Explicit);
        }
        if self.variants && has_implicit {
            variants.push(Variant::Implicit);
        }
        if self.refine {
            variants.push(Variant::Refined);
        }
        if self.vinet.is_some() {
            variants.push(Variant::VINet);
        }
        if self.baseline == Some(Baseline::Pca) {
            variants.push(Variant::Pca);
        }
        variants
    }
}

impl EvalRequest {
    /// The variants of a VI-Net checkpoint: its pose, and the PCA baseline when asked.
    pub fn vinet_variants(&self) -> Vec<Variant> {
        let mut variants = vec![Variant::VINet];
        if self.baseline == Some(Baseline::Pca) {
            variants.push(Variant::Pca);
        }
        variants
    }
}

/// The default output folder of an evaluation of `checkpoint`: `eval/test` inside the run
/// folder the checkpoint belongs to.
pub fn default_output(checkpoint: &Path) -> PathBuf {
    checkpoint::run_folder(checkpoint).join("eval").join("test")
}

/// The outcome of an evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalSummary {
    /// Where results and reports are.
    pub out: PathBuf,
    /// Per variant: its report table (Markdown).
    pub tables: Vec<(Variant, String)>,
    /// The side-by-side summary table (Markdown).
    pub summary: String,
}

/// Loads what the request adds to the evaluated checkpoint `dir`: the second stage with
/// `--iterative` (instance-level splits), VI-Net's rotation with `--vinet` (NOCS splits); and
/// refuses `--variants` for a VI-Net checkpoint.
fn load_companions(
    loaded: &mut LoadedModel,
    config: &Config,
    test: &TestSection,
    dir: &Path,
    request: &EvalRequest,
) -> Result<()> {
    if request.iterative {
        if test.dataset().level() == Level::Category {
            fail!(
                "--iterative applies to YCB-Video and LineMOD splits (the instance-level path of DualPoseNet (Iterative))"
            );
        }
        let overrides = config.iterative.test_overrides();
        loaded
            .dualposenet("--iterative (the second stage)")?
            .load_second_stage(dir, overrides)?;
    }
    if let Some(vinet) = &request.vinet {
        if test.dataset().level() != Level::Category {
            fail!("--vinet applies to NOCS splits (VI-Net estimates category-level rotations)");
        }
        loaded
            .dualposenet("--vinet (VI-Net's rotation on the checkpoint's translation and size)")?
            .load_vinet(vinet)?;
    }
    if request.variants && matches!(loaded, LoadedModel::VINet(_)) {
        fail!(
            "--variants lists DualPoseNet's decoders; a VI-Net checkpoint has one pose, the vinet variant"
        );
    }
    Ok(())
}

/// Evaluates the checkpoint at `checkpoint` (a checkpoint folder, its `model.bpk`, or a run
/// folder) on the configuration's test split.
pub fn evaluate(
    config: &Config,
    checkpoint: &Path,
    device: &Device,
    request: &EvalRequest,
    progress: &dyn Progress,
) -> Result<EvalSummary> {
    let Some(test) = &config.data.test else {
        fail!(Config["data.test"];"the configuration has no [data.test] section");
    };
    let dir = checkpoint::resolve(checkpoint)?;
    let out = request.out.clone().unwrap_or_else(|| default_output(&dir));
    let refine = request
        .refine
        .then(|| config.checkpoint_refine_config(&dir))
        .transpose()?;
    let mut loaded = LoadedModel::load(&dir, device, config.infer_config(), refine)?;
    load_companions(&mut loaded, config, test, &dir, request)?;
    // One sampling seed for both kinds of split: the configuration's.
    let seed = config.optim.seed;
    let variants = match &mut loaded {
        LoadedModel::DualPoseNet(predictor, state) => {
            let variants = request.variants(test.dataset().level(), state.model.implicit);
            predictor.implicit = variants.contains(&Variant::Implicit);
            variants
        }
        LoadedModel::VINet(_) => {
            if test.dataset().level() != Level::Category {
                fail!("a VI-Net checkpoint evaluates on NOCS splits (category level) only");
            }
            request.vinet_variants()
        }
    };
    let step = loaded.step();
    let predictor = loaded.estimator();
    match test {
        TestSection::Nocs(split) => {
            let run = nocs::NocsEval {
                split,
                predictor,
                variants: &variants,
                request,
                seed,
                iou_mode: config.eval.iou_mode,
                step,
                out: &out,
                policy: config.data.frame_policy(),
            };
            run.run(progress)
        }
        TestSection::Ycb(_) | TestSection::Linemod(_) => {
            instance::refuse_nocs_options(request)?;
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let run = instance::InstanceEval {
                predictor,
                variants: &variants,
                limit: request.limit,
                seed,
                policy: config.data.frame_policy(),
            };
            run.evaluate(test, &out, progress)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::TrainError;

    #[test]
    fn a_configuration_without_a_test_split_is_a_config_error_naming_the_key() {
        let config = Config::parse("", &[]).expect("defaults");
        let err = evaluate(
            &config,
            Path::new("nowhere"),
            &Device::flex(),
            &EvalRequest::default(),
            &crate::progress::Quiet,
        )
        .expect_err("no [data.test]");
        assert!(
            matches!(&err, TrainError::Config { key, message }
                if key == "data.test" && message.contains("[data.test]")),
            "{err:?}"
        );
    }

    #[test]
    fn variants_follow_the_request_and_the_output_sits_in_the_run() {
        let request = EvalRequest {
            refine: false,
            variants: false,
            baseline: None,
            overwrite: false,
            gt_masks: false,
            iterative: false,
            vinet: None,
            limit: None,
            out: None,
        };
        let nocs = Level::Category;
        assert_eq!(request.variants(nocs, true), [Variant::Explicit]);
        let all = EvalRequest {
            refine: true,
            variants: true,
            baseline: Some(Baseline::Pca),
            vinet: Some(PathBuf::from("runs/vinet")),
            ..request.clone()
        };
        assert_eq!(
            all.variants(nocs, true),
            [
                Variant::Explicit,
                Variant::Implicit,
                Variant::Refined,
                Variant::VINet,
                Variant::Pca
            ]
        );
        assert_eq!(all.variants(nocs, false).len(), 4, "no implicit decoder");
        let instance = Level::Instance;
        assert_eq!(request.variants(instance, true), [Variant::Explicit]);
        let both = EvalRequest {
            refine: true,
            iterative: true,
            ..request.clone()
        };
        assert_eq!(
            both.variants(instance, true),
            [
                Variant::Explicit,
                Variant::Refined,
                Variant::Iterative,
                Variant::RefinedIterative
            ]
        );
        let refine_only = EvalRequest {
            refine: true,
            ..request
        };
        assert_eq!(refine_only.variants(nocs, true), [Variant::Refined]);
        assert_eq!(
            default_output(Path::new("runs/a/checkpoints/step-00000010")),
            Path::new("runs/a/eval/test")
        );
        assert_eq!(
            default_output(Path::new("/x/ckpt")),
            Path::new("/x/eval/test")
        );
    }
}
