//! Test-time refinement of pose consistency (the paper's Section 4.5).

use burn::optim::GradientsParams;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::ModelError;
use crate::loss::{Loss, consistency_loss};
use crate::model::{DualPoseNet, PoseInput};
use crate::optim::{Adam, AdamForm, AdamSettings, Placement};

/// Refinement settings (network-spec section 9.5); also a configuration's `[refine]` section,
/// every key optional, without `loss`, which is the checkpoint's training loss.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineConfig {
    /// Adam learning rate (constant).
    pub lr: f64,
    /// Stop when the best loss is at most this.
    pub epsilon: f64,
    /// Maximum Adam steps.
    pub max_iters: usize,
    /// The loss (the training loss's; not read from or written to a configuration).
    #[serde(skip)]
    pub loss: Loss,
    /// Where Adam's epsilon enters (TensorFlow's form, as the official code, by default).
    #[serde(default)]
    pub adam_form: AdamForm,
    /// Host or device Adam (by default the host one on CPU backends, the device one elsewhere).
    #[serde(default)]
    pub optimizer: Placement,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            lr: 1e-6,
            epsilon: 5e-5,
            max_iters: 50,
            loss: Loss::OFFICIAL,
            adam_form: AdamForm::TensorFlow,
            optimizer: Placement::Auto,
        }
    }
}

/// The best prediction of one refined instance.
#[derive(Debug, Clone, PartialEq)]
pub struct Refined {
    /// Quaternion (w, x, y, z), camera to object.
    pub quaternion: [f32; 4],
    /// Translation relative to the centroid.
    pub translation: [f32; 3],
    /// Metric size.
    pub size: [f32; 3],
    /// Loss before any step.
    pub initial_loss: f32,
    /// Loss of the kept prediction.
    pub best_loss: f32,
    /// Adam steps taken.
    pub steps: usize,
}

fn values<const N: usize>(t: Tensor<2>) -> [f32; N] {
    let v = t.into_data().try_to_vec_as::<f32>().unwrap_or_default();
    let mut out = [f32::NAN; N];
    for (o, x) in out.iter_mut().zip(v) {
        *o = x;
    }
    out
}

/// Refines one instance (batch 1). `model` holds the trained weights on an autodiff device; it is
/// not modified (the refinement works on a copy, so every instance starts from the trained
/// weights), a fresh Adam is used, only the encoder is updated (both decoders are frozen and
/// differentiated through), and the best-loss prediction is returned.
pub fn refine_instance(
    model: &DualPoseNet,
    input: &PoseInput,
    config: &RefineConfig,
) -> Result<Refined, ModelError> {
    refine_network(model, input, config).map(|(refined, _)| refined)
}

/// [`refine_instance`], also returning the refined network (for inspection and tests).
pub fn refine_network(
    model: &DualPoseNet,
    input: &PoseInput,
    config: &RefineConfig,
) -> Result<(Refined, DualPoseNet), ModelError> {
    if model.implicit.is_none() {
        return Err(ModelError::NoImplicitDecoder);
    }
    if input.batch() != 1 {
        return Err(ModelError::Shape(format!(
            "refinement takes one instance, got a batch of {}",
            input.batch()
        )));
    }
    let mut network = model.clone();
    network.explicit = network.explicit.freeze();
    network.implicit = network.implicit.map(|d| d.freeze());
    network.object_embedding = network.object_embedding.map(|e| e.freeze());
    let settings = AdamSettings {
        form: config.adam_form,
        ..AdamSettings::default()
    };
    let mut optimizer = Adam::new(settings, config.optimizer, &input.points.device());
    let mut best: Option<Refined> = None;
    let mut initial_loss = f32::NAN;
    let mut steps = 0;
    loop {
        let output = network.forward(input.clone());
        let Some(loss) = consistency_loss(&output, input.points.clone(), config.loss) else {
            return Err(ModelError::NoImplicitDecoder);
        };
        let value = loss
            .clone()
            .into_data()
            .try_to_vec_as::<f32>()
            .ok()
            .and_then(|v| v.first().copied())
            .unwrap_or(f32::NAN);
        if steps == 0 {
            initial_loss = value;
        }
        let improved = best.as_ref().is_none_or(|b| value < b.best_loss);
        if improved {
            best = Some(Refined {
                quaternion: values(output.quaternion.clone()),
                translation: values(output.translation.clone()),
                size: values(output.size.clone()),
                initial_loss,
                best_loss: value,
                steps,
            });
        }
        let best_loss = best.as_ref().map_or(f32::INFINITY, |b| b.best_loss);
        if f64::from(best_loss) <= config.epsilon || steps >= config.max_iters || !value.is_finite()
        {
            break;
        }
        let grads = GradientsParams::from_grads(loss.backward(), &network);
        // Nothing else may hold the encoder's buffers while Adam updates them in place.
        drop((output, loss));
        network = optimizer.step(config.lr, network, grads)?;
        steps += 1;
    }
    let mut result = best.ok_or(ModelError::NoImplicitDecoder)?;
    result.initial_loss = initial_loss;
    result.steps = steps;
    Ok((result, network))
}
