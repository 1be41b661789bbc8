//! A fused Adam for CPU backends: one pass over parameter, gradient and both moments per tensor,
//! instead of a dozen element-wise tensor operations.

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;

/// Per-parameter moments.
#[derive(Debug, Clone)]
struct Moments {
    first: Vec<f32>,
    second: Vec<f32>,
    steps: i32,
}

/// Adam with the update of `burn::optim::Adam` (PyTorch's form):
/// `p -= lr * m * sqrt(1 - b2^t) / (1 - b1^t) / (sqrt(v) + eps * sqrt(1 - b2^t))`, computed on the
/// host in one fused, multi-threaded pass per tensor. Parameters without a gradient are left
/// untouched; the state is keyed by parameter id, so one instance serves a whole model.
#[derive(Debug, Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    states: HashMap<ParamId, Moments>,
}

impl Default for FusedAdam {
    /// beta_1 0.9, beta_2 0.999, epsilon 1e-8 (the TensorFlow / PyTorch defaults).
    fn default() -> Self {
        Self::new(0.9, 0.999, 1e-8)
    }
}

impl FusedAdam {
    /// A fresh optimizer.
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        Self {
            beta_1,
            beta_2,
            epsilon,
            states: HashMap::new(),
        }
    }

    /// One step with learning rate `lr` on every parameter of `module` that has a gradient.
    pub fn step<M: Module>(&mut self, lr: f64, module: M, mut grads: GradientsParams) -> M {
        let mut mapper = Mapper {
            optimizer: self,
            grads: &mut grads,
            lr: lr as f32,
        };
        module.map(&mut mapper)
    }
}

struct Mapper<'a> {
    optimizer: &'a mut FusedAdam,
    grads: &'a mut GradientsParams,
    lr: f32,
}

/// The fused update of one chunk.
#[allow(clippy::too_many_arguments)]
fn update(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    beta_1: f32,
    beta_2: f32,
    step_size: f32,
    eps: f32,
) {
    for i in 0..p.len() {
        let gi = g[i];
        let mi = beta_1 * m[i] + (1.0 - beta_1) * gi;
        let vi = beta_2 * v[i] + (1.0 - beta_2) * gi * gi;
        m[i] = mi;
        v[i] = vi;
        p[i] -= step_size * mi / (vi.sqrt() + eps);
    }
}

impl ModuleMapper for Mapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = param.id;
        let Some(grad) = self.grads.remove::<D>(id) else {
            return param;
        };
        let optimizer = &mut *self.optimizer;
        let lr = self.lr;
        param.map(|tensor| {
            let device = tensor.device();
            let shape = tensor.shape();
            let tracked = tensor.is_require_grad();
            let (Ok(mut p), Ok(g)) = (
                tensor.clone().into_data().try_into_vec::<f32>(),
                grad.into_data().try_into_vec::<f32>(),
            ) else {
                return tensor;
            };
            if p.len() != g.len() {
                return tensor;
            }
            let state = optimizer.states.entry(id).or_insert_with(|| Moments {
                first: vec![0.0; p.len()],
                second: vec![0.0; p.len()],
                steps: 0,
            });
            state.steps += 1;
            let bias_1 = 1.0 - optimizer.beta_1.powi(state.steps);
            let bias_2_sqrt = (1.0 - optimizer.beta_2.powi(state.steps)).sqrt();
            let step_size = lr * bias_2_sqrt / bias_1;
            let eps = optimizer.epsilon * bias_2_sqrt;
            let (beta_1, beta_2) = (optimizer.beta_1, optimizer.beta_2);
            let threads = if p.len() < 1 << 16 {
                1
            } else {
                std::thread::available_parallelism()
                    .map(usize::from)
                    .unwrap_or(1)
            };
            let chunk = p.len().div_ceil(threads.max(1)).max(1);
            std::thread::scope(|scope| {
                for (((pc, gc), mc), vc) in p
                    .chunks_mut(chunk)
                    .zip(g.chunks(chunk))
                    .zip(state.first.chunks_mut(chunk))
                    .zip(state.second.chunks_mut(chunk))
                {
                    scope.spawn(move || update(pc, gc, mc, vc, beta_1, beta_2, step_size, eps));
                }
            });
            let updated = Tensor::<D>::from_data(TensorData::new(p, shape), &device);
            if tracked {
                updated.require_grad()
            } else {
                updated
            }
        })
    }
}
