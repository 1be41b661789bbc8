//! The ResNet-18-style encoder of one input map, on SPA-SConv.

use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::layers::{Norm, SpaConv, SpaMaxPool, conv2d};

/// The strides of the four residual layers. The official `ResNet` also asks for dilations 2 and 4
/// in its last two layers, but `_make_layer` builds every block with the running dilation, which
/// stays 1: every official convolution is undilated, and so is every one here.
pub const LAYER_STRIDES: [usize; 4] = [1, 2, 2, 1];

/// The 1x1 projection of a block's shortcut when its stride or width changes.
#[derive(Module, Debug)]
pub struct Shortcut {
    /// 1x1 convolution with the block's stride.
    pub conv: Conv2d,
    /// Its normalisation.
    pub norm: Norm,
}

/// A basic residual block: two SPA-SConvs with normalisation, the shortcut added before the last
/// ReLU.
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// First convolution (with the block's stride).
    pub conv1: SpaConv,
    /// Its normalisation.
    pub norm1: Norm,
    /// Second convolution.
    pub conv2: SpaConv,
    /// Its normalisation.
    pub norm2: Norm,
    /// The projected shortcut; `None` for the identity.
    pub shortcut: Option<Shortcut>,
}

impl BasicBlock {
    /// A block from `c_in` to `c_out` channels with `stride`.
    pub fn new(c_in: usize, c_out: usize, stride: usize, device: &Device) -> Self {
        let shortcut = (stride != 1 || c_in != c_out).then(|| Shortcut {
            conv: conv2d(c_in, c_out, 1, stride, device),
            norm: Norm::new(c_out, device),
        });
        Self {
            conv1: SpaConv::new(c_in, c_out, stride, device),
            norm1: Norm::new(c_out, device),
            conv2: SpaConv::new(c_out, c_out, 1, device),
            norm2: Norm::new(c_out, device),
            shortcut,
        }
    }

    /// `[B, C_in, n, n]` -> `[B, C_out, n / stride, n / stride]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let out = relu(self.norm1.forward(self.conv1.forward(x.clone())));
        let out = self.norm2.forward(self.conv2.forward(out));
        let residual = match &self.shortcut {
            Some(s) => s.norm.forward(s.conv.forward(x)),
            None => x,
        };
        relu(out + residual)
    }
}

/// The encoder of one map: a stem SPA-SConv, SPA-SMaxPool, then four residual layers.
#[derive(Module, Debug)]
pub struct ResNetEncoder {
    /// Stem convolution to `widths[0]` channels.
    pub stem: SpaConv,
    /// Its normalisation.
    pub stem_norm: Norm,
    /// The pool after the stem (halves the grid).
    pub pool: SpaMaxPool,
    /// Residual layers, `blocks[i]` blocks of `widths[i]` channels each.
    pub layers: Vec<Vec<BasicBlock>>,
}

/// The three scales the FPN reads: after the first, second and fourth residual layers.
#[derive(Debug, Clone)]
pub struct EncoderScales {
    /// `[B, widths[0], n/2, n/2]`.
    pub fine: Tensor<4>,
    /// `[B, widths[1], n/4, n/4]`.
    pub middle: Tensor<4>,
    /// `[B, widths[3], n/8, n/8]`.
    pub coarse: Tensor<4>,
}

impl ResNetEncoder {
    /// The encoder of a `c_in`-channel map; `widths` and `blocks` have four entries.
    pub fn new(c_in: usize, widths: &[usize], blocks: &[usize], device: &Device) -> Self {
        let mut layers = Vec::with_capacity(widths.len());
        let mut width = widths[0];
        for ((&w, &count), &stride) in widths.iter().zip(blocks).zip(&LAYER_STRIDES) {
            let mut layer = Vec::with_capacity(count);
            for block in 0..count {
                let stride = if block == 0 { stride } else { 1 };
                layer.push(BasicBlock::new(width, w, stride, device));
                width = w;
            }
            layers.push(layer);
        }
        Self {
            stem: SpaConv::new(c_in, widths[0], 1, device),
            stem_norm: Norm::new(widths[0], device),
            pool: SpaMaxPool::new(),
            layers,
        }
    }

    /// `[B, C_in, n, n]` -> the three scales.
    pub fn forward(&self, x: Tensor<4>) -> EncoderScales {
        let x = relu(self.stem_norm.forward(self.stem.forward(x)));
        let mut x = self.pool.forward(x);
        let mut outputs = Vec::with_capacity(self.layers.len());
        for layer in &self.layers {
            for block in layer {
                x = block.forward(x);
            }
            outputs.push(x.clone());
        }
        let mut outputs = outputs.into_iter();
        let fine = outputs.next().expect("four layers");
        let middle = outputs.next().expect("four layers");
        let coarse = outputs.last().expect("four layers");
        EncoderScales {
            fine,
            middle,
            coarse,
        }
    }
}
