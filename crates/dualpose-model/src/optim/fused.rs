//! The host Adam for CPU backends: one fused pass over parameter, gradient and both moments per
//! tensor, instead of a dozen element-wise tensor operations.

use std::collections::HashMap;

use super::{AdamForm, ParamMarks};
use crate::ModelError;
use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use rayon::prelude::*;

const STATE_MAGIC: &[u8; 8] = b"DPADAM01";
/// Tensors smaller than this are updated on the calling thread.
const PARALLEL_MIN: usize = 1 << 16;
/// Values per parallel task.
const CHUNK: usize = 1 << 15;

/// One chunk of a parameter, its gradient and both moments, as the zipped iterators yield it.
type ChunkSet<'a> = (((&'a mut [f32], &'a [f32]), &'a mut [f32]), &'a mut [f32]);

/// Per-parameter moments.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Moments {
    pub(super) first: Vec<f32>,
    pub(super) second: Vec<f32>,
    pub(super) steps: i32,
}

/// Adam in either [`AdamForm`] (TensorFlow's by default, as the official code), computed on the
/// host in one fused pass per tensor (split over rayon's threads for large tensors). Parameters
/// without a gradient are left untouched; the state is keyed by parameter id, so one instance
/// serves a whole model. The form is a setting, not part of the saved state.
#[derive(Debug, Clone)]
pub struct FusedAdam {
    pub(super) beta_1: f32,
    pub(super) beta_2: f32,
    pub(super) epsilon: f32,
    pub(super) form: AdamForm,
    pub(super) states: HashMap<ParamId, Moments>,
}

impl Default for FusedAdam {
    /// beta_1 0.9, beta_2 0.999, epsilon 1e-8 (the TensorFlow / PyTorch defaults), TensorFlow's
    /// form.
    fn default() -> Self {
        Self::new(0.9, 0.999, 1e-8)
    }
}

impl FusedAdam {
    /// A fresh optimizer in TensorFlow's form.
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        Self {
            beta_1,
            beta_2,
            epsilon,
            form: AdamForm::default(),
            states: HashMap::new(),
        }
    }

    /// The same optimizer (and state) updating in `form`.
    pub fn with_form(mut self, form: AdamForm) -> Self {
        self.form = form;
        self
    }

    /// The state as bytes: `DPADAM01`, the betas and epsilon, then per parameter (sorted by id)
    /// its id, step count, length, first and second moments (little-endian).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut ids: Vec<&ParamId> = self.states.keys().collect();
        ids.sort_by_key(|id| id.val());
        let mut out = Vec::new();
        out.extend_from_slice(STATE_MAGIC);
        for v in [self.beta_1, self.beta_2, self.epsilon] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&(ids.len() as u64).to_le_bytes());
        for id in ids {
            let m = &self.states[id];
            out.extend_from_slice(&id.val().to_le_bytes());
            out.extend_from_slice(&m.steps.to_le_bytes());
            out.extend_from_slice(&(m.first.len() as u64).to_le_bytes());
            for v in m.first.iter().chain(&m.second) {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    }

    /// Restores a state written by [`FusedAdam::to_bytes`] (in TensorFlow's form; set another with
    /// [`FusedAdam::with_form`]). Parameter ids are those of the model the state was saved with
    /// (burnpack files keep them).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ModelError> {
        let fail = |m: &str| ModelError::OptimizerState(m.to_string());
        let mut at = 0usize;
        let mut take = |n: usize| -> Result<&[u8], ModelError> {
            let slice = bytes
                .get(at..at.checked_add(n).ok_or_else(|| fail("length overflow"))?)
                .ok_or_else(|| fail("truncated"))?;
            at += n;
            Ok(slice)
        };
        if take(8)? != STATE_MAGIC {
            return Err(fail("not a FusedAdam state (bad magic)"));
        }
        let f32_at = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        let beta_1 = f32_at(take(4)?);
        let beta_2 = f32_at(take(4)?);
        let epsilon = f32_at(take(4)?);
        let u64_at = |b: &[u8]| {
            let mut a = [0u8; 8];
            a.copy_from_slice(b);
            u64::from_le_bytes(a)
        };
        let count = u64_at(take(8)?);
        let mut states = HashMap::new();
        for _ in 0..count {
            let id = ParamId::from(u64_at(take(8)?));
            let s = take(4)?;
            let steps = i32::from_le_bytes([s[0], s[1], s[2], s[3]]);
            let len = usize::try_from(u64_at(take(8)?)).map_err(|_| fail("length"))?;
            let raw = take(len.checked_mul(8).ok_or_else(|| fail("length overflow"))?)?;
            let values: Vec<f32> = raw.chunks_exact(4).map(f32_at).collect();
            let (first, second) = values.split_at(len);
            states.insert(
                id,
                Moments {
                    first: first.to_vec(),
                    second: second.to_vec(),
                    steps,
                },
            );
        }
        if at != bytes.len() {
            return Err(fail("trailing bytes"));
        }
        Ok(Self {
            beta_1,
            beta_2,
            epsilon,
            form: AdamForm::default(),
            states,
        })
    }

    /// One step with learning rate `lr` on every parameter of `module` that has a gradient.
    /// A parameter that is not `f32` (or whose gradient is not, or differs in size) is an
    /// error: nothing is skipped silently. The parameters before the offending one are updated.
    pub fn step<M: Module>(
        &mut self,
        lr: f64,
        module: M,
        mut grads: GradientsParams,
    ) -> Result<M, ModelError> {
        let mut mapper = Mapper {
            optimizer: self,
            grads: &mut grads,
            lr: lr as f32,
            error: None,
        };
        let module = module.map(&mut mapper);
        match mapper.error {
            Some(e) => Err(e),
            None => Ok(module),
        }
    }
}

struct Mapper<'a> {
    optimizer: &'a mut FusedAdam,
    grads: &'a mut GradientsParams,
    lr: f32,
    /// The first parameter that could not be updated.
    error: Option<ModelError>,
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
        let error = &mut self.error;
        param.map(|tensor| {
            let device = tensor.device();
            let marks = ParamMarks::capture(&tensor);
            // The parameter's buffer is taken, updated in place and handed back: on the CPU
            // backends neither step copies a uniquely owned tensor.
            let mut data = tensor.into_data();
            let grad = grad.into_data();
            let rebuilt =
                |data: TensorData| marks.restore(Tensor::<D>::from_data(data, &device), id);
            let (dtype, grad_dtype) = (data.dtype(), grad.dtype());
            let (Ok(p), Ok(g)) = (data.as_mut_slice::<f32>(), grad.as_slice::<f32>()) else {
                error.get_or_insert(ModelError::OptimizerState(format!(
                    "parameter {} is {dtype:?} with a {grad_dtype:?} gradient; the fused Adam updates f32 parameters only",
                    id.val()
                )));
                return rebuilt(data);
            };
            if p.len() != g.len() {
                error.get_or_insert(ModelError::OptimizerState(format!(
                    "parameter {} has {} values but its gradient {}",
                    id.val(),
                    p.len(),
                    g.len()
                )));
                return rebuilt(data);
            }
            let state = optimizer.states.entry(id).or_insert_with(|| Moments {
                first: vec![0.0; p.len()],
                second: vec![0.0; p.len()],
                steps: 0,
            });
            state.steps += 1;
            let (beta_1, beta_2) = (optimizer.beta_1, optimizer.beta_2);
            let (step_size, eps) = optimizer.form.step_scalars(
                beta_1,
                beta_2,
                optimizer.epsilon,
                lr,
                state.steps,
            );
            let apply = |(((pc, gc), mc), vc): ChunkSet| {
                update(pc, gc, mc, vc, beta_1, beta_2, step_size, eps)
            };
            if p.len() < PARALLEL_MIN {
                apply((((p, g), &mut state.first[..]), &mut state.second[..]));
            } else {
                // Element-wise: the chunking does not change any value.
                p.par_chunks_mut(CHUNK)
                    .zip(g.par_chunks(CHUNK))
                    .zip(state.first.par_chunks_mut(CHUNK))
                    .zip(state.second.par_chunks_mut(CHUNK))
                    .for_each(apply);
            }
            rebuilt(data)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};

    fn weights(layer: &Linear) -> Vec<f32> {
        layer
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap_or_default()
    }

    #[test]
    fn state_round_trips_through_bytes() {
        let device = Device::flex().autodiff();
        device.seed(4);
        let layer = LinearConfig::new(3, 2).init(&device);
        let x = Tensor::<2>::random([5, 3], burn::tensor::Distribution::Default, &device);
        let step = |layer: Linear, optimizer: &mut FusedAdam| {
            let loss = layer.forward(x.clone()).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &layer);
            optimizer.step(1e-2, layer, grads).unwrap()
        };
        let mut optimizer = FusedAdam::default();
        let layer = step(layer, &mut optimizer);
        let bytes = optimizer.to_bytes();
        let mut restored = FusedAdam::from_bytes(&bytes).unwrap();
        assert_eq!(restored.to_bytes(), bytes);
        let a = step(layer.clone(), &mut optimizer);
        let b = step(layer, &mut restored);
        assert_eq!(weights(&a), weights(&b));
        assert!(FusedAdam::from_bytes(&bytes[..bytes.len() - 1]).is_err());
        assert!(FusedAdam::from_bytes(b"garbage!").is_err());
    }

    /// Adam written out literally from its textbook formulas, in f64.
    fn transcribed_adam(form: AdamForm, lr: f64, grads: &[Vec<f64>], start: &[f64]) -> Vec<f64> {
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f64);
        let mut p = start.to_vec();
        let mut m = vec![0.0; p.len()];
        let mut v = vec![0.0; p.len()];
        for (t, g) in grads.iter().enumerate() {
            let t = t as i32 + 1;
            for i in 0..p.len() {
                m[i] = b1 * m[i] + (1.0 - b1) * g[i];
                v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
                p[i] -= match form {
                    // tf.train.AdamOptimizer: lr_t = lr sqrt(1 - b2^t) / (1 - b1^t).
                    AdamForm::TensorFlow => {
                        let lr_t = lr * (1.0 - b2.powi(t)).sqrt() / (1.0 - b1.powi(t));
                        lr_t * m[i] / (v[i].sqrt() + eps)
                    }
                    // torch.optim.Adam: bias-corrected moments, epsilon on sqrt(v_hat).
                    AdamForm::PyTorch => {
                        let m_hat = m[i] / (1.0 - b1.powi(t));
                        let v_hat = v[i] / (1.0 - b2.powi(t));
                        lr * m_hat / (v_hat.sqrt() + eps)
                    }
                };
            }
        }
        p
    }

    #[test]
    fn each_form_matches_its_transcribed_formula() {
        let device = Device::flex();
        // Gradients from tiny (where epsilon dominates) to large, changing sign between steps.
        let scales = [1e-9f64, 3e-8, 1e-6, 1e-3, 0.5, 2.0];
        let grads: Vec<Vec<f64>> = (0..6)
            .map(|t| {
                scales
                    .iter()
                    .enumerate()
                    .map(|(i, s)| {
                        s * if (i + t) % 3 == 0 {
                            -1.0
                        } else {
                            1.0 + 0.1 * t as f64
                        }
                    })
                    .collect()
            })
            .collect();
        let start: Vec<f64> = (0..scales.len()).map(|i| 0.1 * i as f64 - 0.2).collect();
        let lr = 1e-3;
        let mut finals = Vec::new();
        for form in [AdamForm::TensorFlow, AdamForm::PyTorch] {
            let to_tensor = |v: &[f64]| {
                let v: Vec<f32> = v.iter().map(|&x| x as f32).collect();
                Tensor::<1>::from_data(TensorData::new(v, [scales.len()]), &device)
            };
            let mut param = Param::from_tensor(to_tensor(&start));
            let mut optimizer = FusedAdam::default().with_form(form);
            for g in &grads {
                let mut gradients = GradientsParams::new();
                gradients.register(param.id, to_tensor(g));
                param = optimizer
                    .step(lr, ParamHolder { p: param }, gradients)
                    .unwrap()
                    .p;
            }
            let got = param.val().into_data().try_to_vec::<f32>().unwrap();
            let want = transcribed_adam(form, lr, &grads, &start);
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (f64::from(*g) - w).abs() < 1e-7,
                    "{form:?}: {got:?} against {want:?}"
                );
            }
            finals.push(got);
        }
        // On the gradients near epsilon the two forms move the parameter differently.
        let moved = |f: &[f32]| f64::from(f[0]) - start[0];
        assert!(
            moved(&finals[1]).abs() > 2.0 * moved(&finals[0]).abs(),
            "{finals:?}"
        );
    }

    #[derive(Module, Debug)]
    struct ParamHolder {
        p: Param<Tensor<1>>,
    }

    #[test]
    fn parameters_that_are_not_f32_are_an_error_not_skipped() {
        use burn::module::ModuleMapper;
        use burn::tensor::DType;
        struct ToF64;
        impl ModuleMapper for ToF64 {
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                param.map(|t| t.cast(DType::F64).detach().require_grad())
            }
        }
        let device = Device::flex().autodiff();
        let layer = LinearConfig::new(3, 2).init(&device).map(&mut ToF64);
        let x = Tensor::<2>::random([5, 3], burn::tensor::Distribution::Default, &device)
            .cast(DType::F64);
        let loss = layer.forward(x).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &layer);
        let err = FusedAdam::default()
            .step(1e-2, layer, grads)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("F64") && err.contains("f32 parameters only"),
            "{err}"
        );
    }
}
