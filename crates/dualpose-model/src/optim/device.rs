//! The device Adam: Adam as a Burn [`Optimizer`] of tensor operations, run on the parameters'
//! own device, and a driver that keeps its moments keyed by parameter id in the
//! backend-independent layout of the host Adam.

use std::any::Any;
use std::collections::HashMap;
use std::sync::Arc;

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::{AdaptiveMomentumState, GradientsParams, LearningRate, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};

use super::fused::Moments;
use super::{AdamSettings, FusedAdam, ParamMarks};
use crate::ModelError;

/// The per-tensor Adam update, as Burn's [`Optimizer`]: the same operations in the same order
/// as [`FusedAdam`]'s loop (`m = b1 m + (1 - b1) g`, `v = b2 v + ((1 - b2) g) g`,
/// `p -= (s m) / (sqrt(v) + eps)` with [`AdamForm`](super::AdamForm)'s step scalars), as tensor
/// operations that stay on the device and that Burn's fusion merges. Wrapped in
/// [`burn::optim::ModuleOptimizer`] (`rule.into()`) it optimises a module as any Burn optimiser
/// does; [`DeviceAdam`] drives it with a state that converts to the host Adam's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceAdamRule {
    settings: AdamSettings,
}

impl DeviceAdamRule {
    /// The update with these hyper-parameters.
    pub fn new(settings: AdamSettings) -> Self {
        Self { settings }
    }
}

impl Optimizer for DeviceAdamRule {
    type State<const D: usize> = AdaptiveMomentumState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let AdamSettings {
            beta_1,
            beta_2,
            epsilon,
            form,
        } = self.settings;
        let squared = grad.clone().mul_scalar(1.0 - beta_2).mul(grad.clone());
        let scaled = grad.mul_scalar(1.0 - beta_1);
        // From zero moments the host loop's `b m + x` is exactly `x`.
        let (moment_1, moment_2, time) = match state {
            Some(s) => (
                s.moment_1.mul_scalar(beta_1).add(scaled),
                s.moment_2.mul_scalar(beta_2).add(squared),
                s.time + 1,
            ),
            None => (scaled, squared, 1),
        };
        let t = i32::try_from(time).unwrap_or(i32::MAX);
        let (step_size, eps) = form.step_scalars(beta_1, beta_2, epsilon, lr as f32, t);
        let delta = moment_1
            .clone()
            .mul_scalar(step_size)
            .div(moment_2.clone().sqrt().add_scalar(eps));
        let state = AdaptiveMomentumState::new(time, moment_1, moment_2);
        (tensor.sub(delta), Some(state))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.to_device(device)
    }
}

/// The moments of one parameter in its own shape, type-erased over the rank, with the function
/// that reads them back to the host.
#[derive(Clone)]
struct DeviceState {
    state: Arc<dyn Any + Send + Sync>,
    read: fn(&(dyn Any + Send + Sync)) -> Option<Moments>,
}

impl DeviceState {
    fn new<const D: usize>(state: AdaptiveMomentumState<D>) -> Self {
        Self {
            state: Arc::new(state),
            read: read_state::<D>,
        }
    }

    /// The state of rank `D` (`None` for another rank).
    fn take<const D: usize>(self) -> Option<AdaptiveMomentumState<D>> {
        let state = self.state.downcast::<AdaptiveMomentumState<D>>().ok()?;
        Some(Arc::try_unwrap(state).unwrap_or_else(|shared| (*shared).clone()))
    }
}

/// The host copy of a state of rank `D`: its values in row-major order, as the host Adam keeps
/// them.
fn read_state<const D: usize>(state: &(dyn Any + Send + Sync)) -> Option<Moments> {
    let state = state.downcast_ref::<AdaptiveMomentumState<D>>()?;
    let read = |t: &Tensor<D>| t.clone().into_data().try_to_vec::<f32>().ok();
    Some(Moments {
        first: read(&state.moment_1)?,
        second: read(&state.moment_2)?,
        steps: i32::try_from(state.time).unwrap_or(i32::MAX),
    })
}

/// Adam on the device: [`DeviceAdamRule`] applied to every parameter with a gradient, the
/// moments kept on the device in the parameter's shape. They convert to and from [`FusedAdam`]'s
/// (row-major values per parameter id) without knowing the model: moments restored from a saved
/// state stay on the host until the parameter's first step, and are then created on the device
/// of its gradient, in its shape.
#[derive(Clone)]
pub struct DeviceAdam {
    rule: DeviceAdamRule,
    states: HashMap<ParamId, DeviceState>,
    pending: HashMap<ParamId, Moments>,
}

impl std::fmt::Debug for DeviceAdam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeviceAdam")
            .field("rule", &self.rule)
            .field("parameters", &(self.states.len() + self.pending.len()))
            .finish()
    }
}

impl DeviceAdam {
    /// A fresh optimiser.
    pub fn new(settings: AdamSettings) -> Self {
        Self {
            rule: DeviceAdamRule::new(settings),
            states: HashMap::new(),
            pending: HashMap::new(),
        }
    }

    /// The host optimiser's settings and moments, to be uploaded on first use.
    pub(super) fn from_host(host: FusedAdam) -> Self {
        let settings = AdamSettings {
            beta_1: host.beta_1,
            beta_2: host.beta_2,
            epsilon: host.epsilon,
            form: host.form,
        };
        Self {
            rule: DeviceAdamRule::new(settings),
            states: HashMap::new(),
            pending: host.states,
        }
    }

    /// The same settings and moments as a host optimiser (the device moments are read back).
    pub fn to_host(&self) -> FusedAdam {
        let s = self.rule.settings;
        let mut host = FusedAdam::new(s.beta_1, s.beta_2, s.epsilon).with_form(s.form);
        host.states = self.pending.clone();
        for (id, state) in &self.states {
            if let Some(moments) = (state.read)(state.state.as_ref()) {
                host.states.insert(*id, moments);
            }
        }
        host
    }

    /// One step with learning rate `lr` on every parameter of `module` that has a gradient.
    /// A parameter whose saved moments have another length is an error (it and the parameters
    /// after it are left as they were; those before it are updated).
    pub fn step<M: Module>(
        &mut self,
        lr: f64,
        module: M,
        mut grads: GradientsParams,
    ) -> Result<M, ModelError> {
        let mut mapper = Mapper {
            optimizer: self,
            grads: &mut grads,
            lr,
            error: None,
        };
        let module = module.map(&mut mapper);
        match mapper.error {
            Some(e) => Err(e),
            None => Ok(module),
        }
    }

    /// The moments of `id` (a parameter of shape `dims`) on `device`, restored ones uploaded
    /// now; an error when they do not fit the parameter.
    fn state<const D: usize>(
        &mut self,
        id: ParamId,
        dims: [usize; D],
        device: &Device,
    ) -> Result<Option<AdaptiveMomentumState<D>>, ModelError> {
        let len = dims.iter().product::<usize>();
        let misfit = |found: usize| {
            ModelError::OptimizerState(format!(
                "parameter {} has {len} values but its saved moments {found}",
                id.val()
            ))
        };
        if let Some(m) = self.pending.remove(&id) {
            if m.first.len() != len || m.second.len() != len {
                return Err(misfit(m.first.len()));
            }
            let upload = |v: Vec<f32>| Tensor::<D>::from_data(TensorData::new(v, dims), device);
            return Ok(Some(AdaptiveMomentumState::new(
                usize::try_from(m.steps).unwrap_or(0),
                upload(m.first),
                upload(m.second),
            )));
        }
        let Some(state) = self.states.remove(&id) else {
            return Ok(None);
        };
        match state.take::<D>() {
            Some(s) if s.moment_1.dims() == dims => Ok(Some(DeviceAdamRule::to_device(s, device))),
            Some(s) => Err(misfit(s.moment_1.dims().iter().product())),
            None => Err(ModelError::OptimizerState(format!(
                "parameter {} changed its rank between steps",
                id.val()
            ))),
        }
    }
}

struct Mapper<'a> {
    optimizer: &'a mut DeviceAdam,
    grads: &'a mut GradientsParams,
    lr: f64,
    /// The first parameter that could not be updated.
    error: Option<ModelError>,
}

impl ModuleMapper for Mapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = param.id;
        let Some(grad) = self.grads.remove::<D>(id) else {
            return param;
        };
        if self.error.is_some() {
            return param;
        }
        param.map(|tensor| {
            let marks = ParamMarks::capture(&tensor);
            let grad = grad.inner();
            let device = grad.device();
            let state = match self.optimizer.state(id, tensor.dims(), &device) {
                Ok(state) => state,
                Err(e) => {
                    self.error = Some(e);
                    return tensor;
                }
            };
            let value = tensor.inner().to_device(&device);
            let (updated, state) = self.optimizer.rule.step(self.lr, value, grad, state);
            if let Some(state) = state {
                self.optimizer.states.insert(id, DeviceState::new(state));
            }
            marks.restore(updated, id)
        })
    }
}
