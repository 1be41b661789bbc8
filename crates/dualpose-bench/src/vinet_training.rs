//! What VI-Net's two benchmarks share: the trainable parameter count and timed training steps
//! with VI-Net's official Adam.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use dualpose_model::optim::{Adam, AdamForm, AdamSettings, Placement};

use crate::{Result, TrainError, median_seconds};

/// The trainable parameters of a module on an autodiff device: `Module::num_params` also counts
/// the batch norms' running statistics, which are not trained (PyTorch's count of the same
/// network leaves them out).
pub(crate) fn trainable_params<M: Module>(module: &M) -> usize {
    struct Count(usize);
    impl burn::module::ModuleVisitor for Count {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let value = param.val();
            if value.is_require_grad() {
                self.0 += value.shape().num_elements();
            }
        }
    }
    let mut count = Count(0);
    module.visit(&mut count);
    count.0
}

/// The median seconds of a whole training step of `model` (on an autodiff device) under
/// `loss`: forward, backward and the fused host Adam with VI-Net's official settings (betas
/// 0.5 and 0.999, epsilon 1e-6, PyTorch's form) at lr 1e-3, `base` synchronised after each;
/// with the stepped model.
pub(crate) fn timed_training_steps<M: Module>(
    model: M,
    loss: impl Fn(&M) -> Tensor<1>,
    base: &Device,
    iters: usize,
) -> Result<(f64, M)> {
    let settings = AdamSettings {
        beta_1: 0.5,
        beta_2: 0.999,
        epsilon: 1e-6,
        form: AdamForm::PyTorch,
    };
    let device = base.clone().autodiff();
    let mut adam = Adam::new(settings, Placement::Auto, &device);
    let mut slot = Some(model);
    let seconds = median_seconds(iters, || {
        let model = slot
            .take()
            .ok_or_else(|| TrainError::invalid("the model"))?;
        let grads = GradientsParams::from_grads(loss(&model).backward(), &model);
        let stepped = adam.step(1e-3, model, grads)?;
        base.sync()
            .map_err(|e| dualpose_train::TrainError::invalid(format!("{e:?}")))?;
        slot = Some(stepped);
        Ok(())
    })?;
    Ok((
        seconds,
        slot.ok_or_else(|| TrainError::invalid("the model"))?,
    ))
}
