//! VI-Net's building blocks on equirectangular maps `[B, C, H, W]` (rows: colatitude, columns:
//! azimuth): the spherical padding, SPA-SConv and its max pooling, plain convolutions with the
//! official initialisation, and batch normalisation with PyTorch's running statistics.

use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig, Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Initializer, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Pads a square map `[B, C, n, n]` by `m` cells on every side as the official
/// `get_padding_sph_map`: above the first row go its first `m` rows shifted half-way in azimuth
/// (reversed in row order when `m > 1`), below the last row its last `m` rows the same way, then
/// the columns wrap around. Gives `[B, C, n + 2m, n + 2m]`.
pub fn pad_sphere(x: Tensor<4>, m: usize) -> Tensor<4> {
    if m == 0 {
        return x;
    }
    let [_, _, rows, cols] = x.dims();
    let half = cols / 2;
    let cap = |start: usize| {
        let band = x.clone().narrow(2, start, m);
        let band = if m > 1 { band.flip([2]) } else { band };
        // The far half of the azimuth comes first: each cell's neighbour across the pole.
        Tensor::cat(
            vec![
                band.clone().narrow(3, half, cols - half),
                band.narrow(3, 0, half),
            ],
            3,
        )
    };
    let north = cap(0);
    let south = cap(rows - m);
    let x = Tensor::cat(vec![north, x, south], 2);
    let west = x.clone().narrow(3, cols - m, m);
    let east = x.clone().narrow(3, 0, m);
    Tensor::cat(vec![west, x, east], 3)
}

/// The official initialisation of every `nn.Conv2d`: normal with standard deviation
/// `sqrt(2 / (k_h * k_w * c_out))`.
pub fn conv2d(c_in: usize, c_out: usize, kernel: usize, stride: usize, device: &Device) -> Conv2d {
    let std = (2.0 / (kernel * kernel * c_out) as f64).sqrt();
    Conv2dConfig::new([c_in, c_out], [kernel, kernel])
        .with_stride([stride, stride])
        .with_bias(false)
        .with_initializer(Initializer::Normal { mean: 0.0, std })
        .init(device)
}

/// A zero-padded convolution (`padding` cells each side), the official initialisation.
pub fn padded_conv2d(
    c_in: usize,
    c_out: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    device: &Device,
) -> Conv2d {
    let std = (2.0 / (kernel * kernel * c_out) as f64).sqrt();
    Conv2dConfig::new([c_in, c_out], [kernel, kernel])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(
            padding, padding, padding, padding,
        ))
        .with_bias(false)
        .with_initializer(Initializer::Normal { mean: 0.0, std })
        .init(device)
}

/// A pointwise `nn.Conv1d` with PyTorch's default initialisation (Burn's default is the same
/// Kaiming-uniform bound `1 / sqrt(fan_in)`).
pub fn pointwise_conv1d(c_in: usize, c_out: usize, bias: bool, device: &Device) -> Conv1d {
    Conv1dConfig::new(c_in, c_out, 1)
        .with_bias(bias)
        .init(device)
}

/// SPA-SConv: a 3x3 convolution on the spherically padded map, taken at each cell as the
/// maximum of the plain pass and the pass on the map flipped upside down (flipped back), so that
/// the response does not depend on which pole is up.
#[derive(Module, Debug)]
pub struct SpaConv {
    /// The shared 3x3 kernel (no bias), applied without padding.
    pub conv: Conv2d,
}

impl SpaConv {
    /// A 3x3 SPA-SConv from `c_in` to `c_out` channels with `stride`.
    pub fn new(c_in: usize, c_out: usize, stride: usize, device: &Device) -> Self {
        Self {
            conv: conv2d(c_in, c_out, 3, stride, device),
        }
    }

    /// `[B, C_in, n, n]` -> `[B, C_out, n / stride, n / stride]`. Both passes run as one
    /// convolution over the batch and its flipped copy.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = pad_sphere(x, 1);
        let b = x.dims()[0];
        let both = Tensor::cat(vec![x.clone(), x.flip([2])], 0);
        let both = profile::timed(&self.conv, both);
        let plain = both.clone().narrow(0, 0, b);
        let flipped = both.narrow(0, b, b).flip([2]);
        // Ties keep the plain pass, as `torch.stack(..).max(0)` does.
        let mask = flipped.clone().greater(plain.clone());
        plain.mask_where(mask, flipped)
    }
}

/// `conv` (no padding, no bias) on `x`: without autodiff as the product of its kernel with the
/// unfolded input, which flex runs 1.2 times faster than its convolution on the paper network's
/// batch-1 forward (`docs/benchmarks.md`); with autodiff as the convolution, whose backward is
/// twice as fast as the unfolding's.
fn convolve(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    if x.device().is_autodiff() {
        conv.forward(x)
    } else {
        unfolded(conv, x)
    }
}

/// `conv` (no padding, no bias) as the product of its kernel with the unfolded input:
/// `[B, C_in, H, W]` -> `[B, C_out, H', W']`.
fn unfolded(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [b, _, h, w] = x.dims();
    let weight = conv.weight.val();
    let [c_out, c_in, k, _] = weight.dims();
    let [stride, _] = conv.stride;
    let (ho, wo) = ((h - k) / stride + 1, (w - k) / stride + 1);
    let columns: Tensor<3> = burn::tensor::module::unfold4d(
        x,
        [k, k],
        burn::tensor::ops::UnfoldOptions::new([stride, stride], [0, 0], [1, 1]),
    );
    weight
        .reshape([1, c_out, c_in * k * k])
        .matmul(columns)
        .reshape([b, c_out, ho, wo])
}

/// Per-convolution timings of SPA-SConv for `dualpose bench vinet`: off unless
/// [`profile::convolutions`] runs, which times each convolution alone (the device synchronised
/// before and after it).
pub mod profile {
    use std::cell::RefCell;
    use std::time::Instant;

    use burn::nn::conv::Conv2d;
    use burn::prelude::*;

    /// One convolution as it ran.
    #[derive(Debug, Clone, PartialEq)]
    pub struct ConvTiming {
        /// Input `[B, C_in, H, W]` (padded; the batch holds both passes).
        pub input: [usize; 4],
        /// Output `[B, C_out, H', W']`.
        pub output: [usize; 4],
        /// Seconds.
        pub seconds: f64,
    }

    impl ConvTiming {
        /// Multiply-adds of the 3x3 kernel.
        pub fn macs(&self) -> f64 {
            let [b, c_out, h, w] = self.output;
            (b * c_out * h * w * self.input[1] * 9) as f64
        }

        /// Bytes read and written as float32: input, kernel, output.
        pub fn bytes(&self) -> f64 {
            let [_, c_out, _, _] = self.output;
            let elements = self.input.iter().product::<usize>()
                + c_out * self.input[1] * 9
                + self.output.iter().product::<usize>();
            4.0 * elements as f64
        }
    }

    thread_local! {
        static TIMINGS: RefCell<Option<Vec<ConvTiming>>> = const { RefCell::new(None) };
    }

    /// Runs `f` with every SPA-SConv convolution on this thread timed; returns its result and
    /// the timings in order.
    pub fn convolutions<T>(f: impl FnOnce() -> T) -> (T, Vec<ConvTiming>) {
        TIMINGS.with(|t| *t.borrow_mut() = Some(Vec::new()));
        let out = f();
        let timings = TIMINGS.with(|t| t.borrow_mut().take()).unwrap_or_default();
        (out, timings)
    }

    /// `conv.forward(x)`, timed when profiling.
    pub(crate) fn timed(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
        if !TIMINGS.with(|t| t.borrow().is_some()) {
            return super::convolve(conv, x);
        }
        let device = x.device();
        let input = x.dims();
        let _ = device.sync();
        let start = Instant::now();
        let y = super::convolve(conv, x);
        let _ = device.sync();
        let seconds = start.elapsed().as_secs_f64();
        let output = y.dims();
        TIMINGS.with(|t| {
            if let Some(list) = t.borrow_mut().as_mut() {
                list.push(ConvTiming {
                    input,
                    output,
                    seconds,
                });
            }
        });
        y
    }
}

/// SPA-SMaxPool: 3x3 max pooling with stride 2 on the spherically padded map.
#[derive(Module, Debug)]
pub struct SpaMaxPool {
    /// The unpadded pool.
    pub pool: MaxPool2d,
}

impl SpaMaxPool {
    /// The official 3x3, stride-2 pool.
    pub fn new() -> Self {
        Self {
            pool: MaxPool2dConfig::new([3, 3]).with_strides([2, 2]).init(),
        }
    }

    /// `[B, C, n, n]` -> `[B, C, n / 2, n / 2]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.pool.forward(pad_sphere(x, 1))
    }
}

impl Default for SpaMaxPool {
    fn default() -> Self {
        Self::new()
    }
}

/// Batch normalisation as PyTorch's `BatchNorm1d` / `BatchNorm2d` (eps 1e-5, momentum 0.1):
/// batch statistics on an autodiff device in training mode, running statistics otherwise; the
/// running variance takes the unbiased batch variance, as PyTorch's does (Burn's own takes the
/// biased one).
#[derive(Module, Debug)]
pub struct Norm {
    /// The affine parameters and running statistics.
    pub bn: BatchNorm,
}

impl Norm {
    /// Normalisation of `channels` channels, weight 1 and bias 0 (the official initialisation).
    pub fn new(channels: usize, device: &Device) -> Self {
        Self {
            bn: BatchNormConfig::new(channels).init(device),
        }
    }

    /// `[B, C, ...]` -> `[B, C, ...]`.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let bn = &self.bn;
        if !(x.device().is_autodiff() && bn.training.is_enabled()) {
            return bn.forward(x);
        }
        let dims = x.dims();
        let count = dims.iter().product::<usize>() / dims[1];
        let device = x.device();
        let (output, batch_mean, batch_var) = if D == 2 {
            let (output, mean, var) = self.rows_train(x.reshape([count, dims[1]]));
            (output.reshape(dims), mean, var)
        } else {
            let result = burn::tensor::module::batch_norm_train(
                x,
                bn.gamma.val(),
                bn.beta.val(),
                bn.epsilon,
            );
            (result.output, result.mean, result.variance)
        };
        let unbiased = count as f64 / (count.max(2) - 1) as f64;
        let momentum = bn.momentum;
        let mean = bn.running_mean.value_sync().to_device(&device) * (1.0 - momentum)
            + batch_mean.detach() * momentum;
        let var = bn.running_var.value_sync().to_device(&device) * (1.0 - momentum)
            + batch_var.detach() * (momentum * unbiased);
        bn.running_mean.update(mean.detach());
        bn.running_var.update(var.detach());
        output
    }

    /// Training-mode normalisation of rows `[N, C]` by their batch statistics, written out
    /// (mean, centred square, division): for the point layers' long, narrow inputs it runs forward
    /// and backward 1.3 to 2.4 times faster on flex than the fused `batch_norm_train`, which
    /// reduces along the strided channel layout. Returns the output and the batch's mean and
    /// biased variance `[C]`.
    fn rows_train(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<1>, Tensor<1>) {
        let bn = &self.bn;
        let [_, c] = x.dims();
        let mean = column_mean(x.clone());
        let centred = x - mean.clone();
        let var = column_mean(centred.clone().powi_scalar(2));
        let scale = bn.gamma.val().reshape([1, c]) / (var.clone() + bn.epsilon).sqrt();
        let output = centred * scale + bn.beta.val().reshape([1, c]);
        (output, mean.reshape([c]), var.reshape([c]))
    }
}

/// The mean of each column of `x` `[N, C]` -> `[1, C]`, summed in blocks of about `sqrt(N)`
/// rows (a divisor of `N`) and the block means averaged: float32 sums over hundreds of
/// thousands of rows in one pass lose about 1e-4 of the statistics, which the blocks keep near
/// 1e-6.
fn column_mean(x: Tensor<2>) -> Tensor<2> {
    let [n, c] = x.dims();
    let root = (n as f64).sqrt().ceil() as usize;
    let block = (root.max(1)..=n)
        .find(|d| n.is_multiple_of(*d))
        .unwrap_or(n.max(1));
    x.reshape([n / block, block, c])
        .mean_dim(1)
        .mean_dim(0)
        .reshape([1, c])
}

/// A convolution-free block head: `relu(norm(x))`.
pub fn norm_relu<const D: usize>(norm: &Norm, x: Tensor<D>) -> Tensor<D> {
    relu(norm.forward(x))
}

/// SPA-SConv, batch normalisation and ReLU: the fusion and pyramid layers of the FPN.
#[derive(Module, Debug)]
pub struct SpaConvBn {
    /// The convolution.
    pub conv: SpaConv,
    /// Its normalisation.
    pub norm: Norm,
}

impl SpaConvBn {
    /// A stride-1 block from `c_in` to `c_out` channels.
    pub fn new(c_in: usize, c_out: usize, device: &Device) -> Self {
        Self {
            conv: SpaConv::new(c_in, c_out, 1, device),
            norm: Norm::new(c_out, device),
        }
    }

    /// `norm(conv(x))`, before any activation: `[B, C_in, n, n]` -> `[B, C_out, n, n]`.
    pub fn linear(&self, x: Tensor<4>) -> Tensor<4> {
        self.norm.forward(self.conv.forward(x))
    }

    /// `relu(norm(conv(x)))`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.linear(x))
    }
}
