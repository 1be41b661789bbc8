//! Per-channel PReLU on channels-last tensors.

use burn::module::Param;
use burn::nn::Initializer;
use burn::prelude::*;

/// Configuration of [`ChannelPrelu`].
#[derive(Config, Debug)]
pub struct ChannelPreluConfig {
    /// Number of channels (the last axis).
    pub channels: usize,
    /// Initial negative slope.
    #[config(default = 0.1)]
    pub alpha_init: f64,
}

impl ChannelPreluConfig {
    /// Creates the activation with every slope set to `alpha_init`.
    pub fn init(&self, device: &Device) -> ChannelPrelu {
        ChannelPrelu {
            alpha: Initializer::Constant {
                value: self.alpha_init,
            }
            .init([self.channels], device),
        }
    }
}

/// `y = max(x, 0) + alpha_c min(x, 0)`, with one trainable `alpha` per channel.
#[derive(Module, Debug)]
pub struct ChannelPrelu {
    /// Slopes `[C]`.
    pub alpha: Param<Tensor<1>>,
}

impl ChannelPrelu {
    /// `[..., C]` -> `[..., C]`.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let [channels] = self.alpha.dims();
        let mut shape = [1usize; D];
        shape[D - 1] = channels;
        let alpha = self.alpha.val().reshape(shape);
        let positive = burn::tensor::activation::relu(x.clone());
        let negative = x - positive.clone();
        positive + negative * alpha
    }
}
