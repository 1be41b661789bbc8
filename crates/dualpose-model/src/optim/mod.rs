//! Adam, in the two implementations the trainer and the refinement choose between:
//!
//! - [`FusedAdam`] (`fused`): on the host, one fused pass per tensor over parameter, gradient and
//!   both moments; the fast choice where tensors live in host memory (flex, ndarray);
//! - [`DeviceAdam`] (`device`): a Burn [`Optimizer`](burn::optim::Optimizer) of tensor
//!   operations on the parameter's own device, which Burn's fusion merges into a few kernels;
//!   the choice for GPU backends, where the host Adam would copy every parameter, gradient and
//!   moment to the host and back each step.
//!
//! Both compute exactly the same update in the same [`AdamForm`], and both save their state in
//! one backend-independent format ([`FusedAdam::to_bytes`]), so a run moves between them (and
//! between backends) on resume. [`Adam`] is the one the callers hold.

mod device;
mod fused;

pub use device::{DeviceAdam, DeviceAdamRule};
pub use fused::FusedAdam;

use burn::module::{Module, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Device, GradientCheckpointingStrategy, Tensor};
use serde::{Deserialize, Serialize};

use crate::ModelError;

/// Where Adam's epsilon enters the update. With `m`, `v` the moments after `t` steps and
/// `c = sqrt(1 - b2^t) / (1 - b1^t)`:
///
/// - TensorFlow (`tf.train.AdamOptimizer`, the official code): `p -= lr c m / (sqrt(v) + eps)`;
/// - PyTorch (`torch.optim.Adam`, `burn::optim::Adam`): `p -= lr c m / (sqrt(v) + eps sqrt(1 - b2^t))`,
///   i.e. epsilon added to the bias-corrected `sqrt(v_hat)`.
///
/// They differ most in the first steps: at t = 1 with b2 = 0.999 the TensorFlow epsilon is
/// 1 / sqrt(0.001) = 31.6 times larger in effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AdamForm {
    /// Epsilon added to the uncorrected `sqrt(v)` (the official code's optimiser).
    #[default]
    TensorFlow,
    /// Epsilon added to the bias-corrected `sqrt(v_hat)`.
    PyTorch,
}

impl AdamForm {
    /// The two scalars of step `t` (1-based) of the update `p -= step_size m / (sqrt(v) + eps)`,
    /// computed in f32 in one fixed order, so both implementations use identical values.
    pub(crate) fn step_scalars(
        self,
        beta_1: f32,
        beta_2: f32,
        epsilon: f32,
        lr: f32,
        t: i32,
    ) -> (f32, f32) {
        let bias_1 = 1.0 - beta_1.powi(t);
        let bias_2_sqrt = (1.0 - beta_2.powi(t)).sqrt();
        let eps = match self {
            Self::TensorFlow => epsilon,
            Self::PyTorch => epsilon * bias_2_sqrt,
        };
        (lr * bias_2_sqrt / bias_1, eps)
    }
}

/// Which Adam implementation runs (config keys `optim.optimizer` and `refine.optimizer`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Placement {
    /// The host Adam on CPU backends (flex, ndarray), the device Adam on every other backend.
    #[default]
    Auto,
    /// Always the host [`FusedAdam`].
    Host,
    /// Always the device [`DeviceAdam`].
    Device,
}

impl Placement {
    /// Whether the device Adam runs for parameters on `device`.
    pub fn on_device(self, device: &Device) -> bool {
        match self {
            Self::Auto => !is_host_device(device),
            Self::Host => false,
            Self::Device => true,
        }
    }
}

/// Whether `device` (or the device its autodiff wraps) keeps tensors in host memory: the flex
/// and ndarray CPU backends.
pub fn is_host_device(device: &Device) -> bool {
    // Device equality compares the hardware and ignores autodiff.
    #[cfg(feature = "flex")]
    if *device == Device::flex() {
        return true;
    }
    #[cfg(feature = "ndarray")]
    #[allow(deprecated)]
    if *device == Device::ndarray() {
        return true;
    }
    let _ = device;
    false
}

/// What Burn keeps on a parameter tensor beside its values, taken before an optimiser replaces
/// the tensor and put back on the new one: whether it requires a gradient, its distributed
/// (all-reduce) mark and its gradient-checkpointing strategy. The same bookkeeping as Burn's own
/// optimisers.
pub(crate) struct ParamMarks {
    autodiff: bool,
    require_grad: bool,
    distributed: bool,
    checkpointing: Option<GradientCheckpointingStrategy>,
}

impl ParamMarks {
    /// The marks of `parameter`.
    pub(crate) fn capture<const D: usize>(parameter: &Tensor<D>) -> Self {
        // The distributed mark lives in the autodiff graph: a plain tensor has none.
        let autodiff = parameter.is_autodiff();
        Self {
            autodiff,
            require_grad: parameter.is_require_grad(),
            distributed: autodiff && parameter.is_distributed(),
            checkpointing: parameter.gradient_checkpointing_strategy(),
        }
    }

    /// `updated` (the new values on the parameter's device, with or without autodiff) with the
    /// marks put back.
    pub(crate) fn restore<const D: usize>(self, updated: Tensor<D>, id: ParamId) -> Tensor<D> {
        let mut parameter = if self.autodiff {
            updated.autodiff()
        } else {
            updated
        };
        if let Some(strategy) = self.checkpointing {
            parameter = parameter.with_gradient_checkpointing_strategy(strategy);
        }
        if self.require_grad {
            parameter = parameter.require_grad();
        }
        if self.distributed {
            parameter = parameter.set_distributed(id);
        }
        parameter
    }
}

/// The hyper-parameters of either implementation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamSettings {
    /// First-moment decay.
    pub beta_1: f32,
    /// Second-moment decay.
    pub beta_2: f32,
    /// Epsilon (where it enters: `form`).
    pub epsilon: f32,
    /// TensorFlow's or PyTorch's update.
    pub form: AdamForm,
}

/// The default betas of Adam (the official code's and TensorFlow's), as a configuration writes
/// them.
pub const DEFAULT_BETAS: [f64; 2] = [0.9, 0.999];
/// The default epsilon of Adam.
pub const DEFAULT_EPSILON: f64 = 1e-8;

impl Default for AdamSettings {
    /// [`DEFAULT_BETAS`], [`DEFAULT_EPSILON`], TensorFlow's form.
    fn default() -> Self {
        Self {
            beta_1: DEFAULT_BETAS[0] as f32,
            beta_2: DEFAULT_BETAS[1] as f32,
            epsilon: DEFAULT_EPSILON as f32,
            form: AdamForm::TensorFlow,
        }
    }
}

/// Adam on the host or on the device, chosen by a [`Placement`] for the parameters' device.
#[derive(Debug, Clone)]
pub enum Adam {
    /// [`FusedAdam`].
    Host(FusedAdam),
    /// [`DeviceAdam`].
    Device(DeviceAdam),
}

impl Adam {
    /// A fresh optimiser for parameters on `device`.
    pub fn new(settings: AdamSettings, placement: Placement, device: &Device) -> Self {
        let host = FusedAdam::new(settings.beta_1, settings.beta_2, settings.epsilon)
            .with_form(settings.form);
        Self::from_host(host, placement, device)
    }

    /// Restores a state written by [`Adam::to_bytes`] by either implementation on any backend,
    /// for parameters on `device`, updating in `form` (the form is a setting, not state).
    pub fn from_bytes(
        bytes: &[u8],
        form: AdamForm,
        placement: Placement,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let host = FusedAdam::from_bytes(bytes)?.with_form(form);
        Ok(Self::from_host(host, placement, device))
    }

    /// The optimiser `placement` chooses for parameters on `device`, holding the settings and
    /// moments of `host`.
    pub fn from_host(host: FusedAdam, placement: Placement, device: &Device) -> Self {
        if placement.on_device(device) {
            Self::Device(DeviceAdam::from_host(host))
        } else {
            Self::Host(host)
        }
    }

    /// The state in the backend-independent format of [`FusedAdam::to_bytes`] (the device
    /// moments are read back to the host).
    pub fn to_bytes(&self) -> Vec<u8> {
        match self {
            Self::Host(adam) => adam.to_bytes(),
            Self::Device(adam) => adam.to_host().to_bytes(),
        }
    }

    /// One step with learning rate `lr` on every parameter of `module` that has a gradient.
    pub fn step<M: Module>(
        &mut self,
        lr: f64,
        module: M,
        grads: GradientsParams,
    ) -> Result<M, ModelError> {
        match self {
            Self::Host(adam) => adam.step(lr, module, grads),
            Self::Device(adam) => adam.step(lr, module, grads),
        }
    }

    /// `"host"` or `"device"`, for logs and benchmarks.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Host(_) => "host",
            Self::Device(_) => "device",
        }
    }
}

#[cfg(test)]
mod tests;
