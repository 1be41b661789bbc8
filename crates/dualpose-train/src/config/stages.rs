//! How the stages train and are checked: `[optim]`, `[train]`, `[checkpoint]`, `[log]`, `[eval]`
//! and `[iterative]` (DualPoseNet (Iterative)'s second stage).

use super::*;
use crate::schedule::{Schedule, Shape};
use dualpose_model::symmetric_loss::SymmetryLoss;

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
    /// How the first stage's loss treats symmetric objects: `canonical` (default: canonicalised
    /// targets) or `invariant` (blind to a continuous symmetry's twist, the minimum over a
    /// finite group; `dualpose_model::symmetric_loss`).
    pub symmetry: SymmetryLoss,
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
            symmetry: SymmetryLoss::Canonical,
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
    /// Model points of the loss under `loss_on = "model"`: unset, the 500 of each model drawn
    /// once into the cache's `models.json`; `N`, N drawn anew for every item from the whole
    /// model (DenseFusion: 2,600 on YCB-Video, 500 on LineMOD). Validation keeps the fixed 500.
    pub model_points: Option<usize>,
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
            model_points: None,
            perturb_degrees: 0.0,
            perturb_translation: 0.0,
            start_margin: 0.0,
            test_checkpoint: StageCheckpoint::Best,
        }
    }
}

/// The stages' learning-rate schedules, made from their sections (here, so that the schedule
/// does not depend on the configuration).
impl Schedule {
    /// The schedule of `[optim]` (the first stage).
    pub fn of(optim: &OptimSection) -> Self {
        let shape = match optim.schedule {
            ScheduleKind::Step => Shape::Step {
                rate: optim.lr_decay_rate,
                every: optim.lr_decay_steps,
            },
            ScheduleKind::WarmupCosine => Shape::WarmupCosine {
                warmup: optim.warmup_steps,
                warmup_factor: optim.warmup_factor,
                total: if optim.cosine_steps == 0 {
                    optim.max_steps
                } else {
                    optim.cosine_steps
                },
            },
        };
        Self {
            lr: optim.lr,
            shape,
            floor: optim.lr_floor,
        }
    }

    /// The schedule of `[iterative]` (the second stage): halved every `lr_decay_steps` of its
    /// own steps, with no floor.
    pub fn of_iterative(iterative: &IterativeSection) -> Self {
        Self::step(iterative.lr, 0.5, iterative.lr_decay_steps, 0.0)
    }
}
