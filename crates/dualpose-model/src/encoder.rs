//! The pose encoder Phi: spherical streams, Spherical Fusion, multi-scale aggregation.

use burn::module::Param;
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;
use dualpose_sphere::{SphereTransform, SphericalConv, SphericalConvConfig, WeightedAveragePool};

use crate::ModelError;
use crate::config::{DualPoseNetConfig, EncoderVariant, FusionReduce};
use crate::optim::is_host_device;

/// A fully connected layer with Glorot-uniform weights and zero bias (the official init).
/// `fan_in` may exceed `d_in` when the layer is one block of a wider official layer.
pub(crate) fn dense(
    d_in: usize,
    d_out: usize,
    fan_in: usize,
    bias: bool,
    device: &Device,
) -> Linear {
    let mut layer = LinearConfig::new(d_in, d_out).with_bias(bias).init(device);
    let bound = (6.0 / (fan_in + d_out) as f64).sqrt();
    layer.weight = Initializer::Uniform {
        min: -bound,
        max: bound,
    }
    .init([d_in, d_out], device);
    if bias {
        layer.bias = Some(Param::from_tensor(Tensor::zeros([d_out], device)));
    }
    layer
}

/// A stack of [`dense`] layers from `d_in` through `widths` (each with its own fan-in, with a
/// bias), and the width of the last.
pub(crate) fn dense_stack(d_in: usize, widths: &[usize], device: &Device) -> (Vec<Linear>, usize) {
    let mut width = d_in;
    let layers = widths
        .iter()
        .map(|&w| {
            let layer = dense(width, w, width, true, device);
            width = w;
            layer
        })
        .collect();
    (layers, width)
}

/// `fc.forward(x)`, except for one row on a CPU backend without autodiff (inference): there the
/// product with the weight `[K, N]` is a matrix-vector product, which Burn's CPU matmul runs on
/// one thread; the rows of the weight are split into one contiguous block per rayon thread,
/// each block's product runs on its own thread and the partial results are summed. The same
/// value up to the order of the additions.
pub fn fully_connected(fc: &Linear, x: Tensor<2>) -> Tensor<2> {
    let threads = matvec_threads(&x);
    if threads < 2 {
        return fc.forward(x);
    }
    let [_, k] = x.dims();
    let weight = fc.weight.val();
    let [_, n_out] = weight.dims();
    let block = k.div_ceil(threads);
    let partial = |start: usize| {
        let end = (start + block).min(k);
        x.clone()
            .slice([0..1, start..end])
            .matmul(weight.clone().slice([start..end, 0..n_out]))
    };
    let starts: Vec<usize> = (0..threads).map(|t| t * block).filter(|&s| s < k).collect();
    let products: Vec<Tensor<2>> = {
        use rayon::prelude::*;
        starts.par_iter().map(|&start| partial(start)).collect()
    };
    let sum = products
        .into_iter()
        .reduce(|a, b| a + b)
        .expect("at least one block");
    match &fc.bias {
        Some(bias) => sum + bias.val().unsqueeze::<2>(),
        None => sum,
    }
}

/// The threads [`fully_connected`] splits the product of `x` over: at least 2 when it splits
/// (one row, enough columns, a CPU backend, no autodiff), else 1.
pub fn matvec_threads(x: &Tensor<2>) -> usize {
    let [rows, k] = x.dims();
    let threads = rayon::current_num_threads().min(k / MATVEC_BLOCK_MIN);
    if rows != 1 || threads < 2 || x.is_autodiff() || !is_host_device(&x.device()) {
        return 1;
    }
    threads
}

/// Rows of the weight below which a matrix-vector product is not split.
const MATVEC_BLOCK_MIN: usize = 4096;

/// Spherical blocks of one encoder index.
#[derive(Module, Debug)]
pub struct EncoderStage {
    /// P-stream block (or the single stream of the early-fusion encoder).
    pub p: Option<SphericalConv>,
    /// X-stream block.
    pub x: Option<SphericalConv>,
    /// Spherical Fusion block on `[P, X]`.
    pub fusion: Option<SphericalConv>,
    /// Pooling after the stream blocks.
    pub pool: Option<WeightedAveragePool>,
    /// Whether the aggregation reads this stage.
    pub tap: bool,
}

/// The pose encoder.
#[derive(Module, Debug)]
pub struct PoseEncoder {
    /// One stage per encoder index.
    pub stages: Vec<EncoderStage>,
    /// `flatten_conv*`: one FC per tap.
    pub aggregation: Vec<Linear>,
    /// `fc1`, `fc2`, ...
    pub fc: Vec<Linear>,
    /// Leaky-ReLU slope.
    pub leaky_slope: f64,
    /// 0 = TwoStream, 1 = EarlyFusion, 2 = LateFusion.
    variant: usize,
    /// 0 = Max, 1 = Avg, 2 = Cat.
    reduce: usize,
}

/// The outputs of one encoder stage's blocks (`[n, n, B, C]`, after the PReLU, before pooling);
/// `None` for a block the stage does not have.
#[derive(Debug, Clone, Default)]
pub struct StageMaps {
    /// The P-stream block.
    pub p: Option<Tensor<4>>,
    /// The X-stream block.
    pub x: Option<Tensor<4>>,
    /// The fusion block.
    pub fusion: Option<Tensor<4>>,
}

/// One block's output, as [`PoseEncoder::traverse`] reports it.
enum BlockOutput<'a> {
    P(&'a Tensor<4>),
    X(&'a Tensor<4>),
    Fusion(&'a Tensor<4>),
}

/// The encoder's result.
#[derive(Debug, Clone)]
pub struct EncoderOutput {
    /// The pose feature f, `[B, D]`.
    pub feature: Tensor<2>,
    /// The spherical maps read by the aggregation, `[g, g, B, C]` each.
    pub taps: Vec<Tensor<4>>,
}

fn variant_code(v: EncoderVariant) -> usize {
    match v {
        EncoderVariant::TwoStream => 0,
        EncoderVariant::EarlyFusion => 1,
        EncoderVariant::LateFusion => 2,
    }
}

fn reduce_code(r: FusionReduce) -> usize {
    match r {
        FusionReduce::Max => 0,
        FusionReduce::Avg => 1,
        FusionReduce::Cat => 2,
    }
}

impl PoseEncoder {
    /// Builds the encoder of `config` (initialised as the official code).
    pub fn new(config: &DualPoseNetConfig, device: &Device) -> Result<Self, ModelError> {
        let plan = config.plan()?;
        let mut transforms: Vec<SphereTransform> = Vec::new();
        let mut transform_for = |grid: usize| -> Result<SphereTransform, ModelError> {
            if let Some(t) = transforms.iter().find(|t| t.grid() == grid) {
                return Ok(t.clone());
            }
            let t = SphereTransform::new(grid, config.transform, device)?;
            transforms.push(t.clone());
            Ok(t)
        };
        let conv = |grid: usize, c_in: usize, c_out: usize, t: SphereTransform| {
            SphericalConvConfig::new(grid, c_in, c_out)
                .with_anchors(config.anchors)
                .with_transform(config.transform)
                .with_prelu_init(config.prelu_init)
                .init_with_transform(t, device)
        };
        let early = config.encoder == EncoderVariant::EarlyFusion;
        let (mut c_p, mut c_x) = if early {
            (config.p_channels + config.x_channels, 0)
        } else {
            (config.p_channels, config.x_channels)
        };
        let mut stages = Vec::with_capacity(plan.len());
        let mut tap_sizes = Vec::new();
        for layer in &plan {
            let out = config.channels[layer.index];
            let t = transform_for(layer.grid)?;
            let mut stage = EncoderStage {
                p: None,
                x: None,
                fusion: None,
                pool: None,
                tap: layer.tap,
            };
            if layer.fusion {
                stage.fusion = Some(conv(layer.grid, c_p + c_x, out, t)?);
                c_p += out;
                c_x += out;
                tap_sizes.push(layer.grid * layer.grid * out);
            } else {
                stage.p = Some(conv(layer.grid, c_p, out, t.clone())?);
                if !early {
                    stage.x = Some(conv(layer.grid, c_x, out, t)?);
                    c_x = out;
                }
                c_p = out;
                if layer.tap {
                    let streams = if early { 1 } else { 2 };
                    tap_sizes.push(layer.grid * layer.grid * out * streams);
                }
                if layer.pool {
                    stage.pool = Some(WeightedAveragePool::new(layer.grid, device)?);
                }
            }
            stages.push(stage);
        }
        let aggregation: Vec<Linear> = tap_sizes
            .iter()
            .map(|&size| dense(size, config.agg_width, size, true, device))
            .collect();
        let width = if config.reduce == FusionReduce::Cat {
            config.agg_width * tap_sizes.len()
        } else {
            config.agg_width
        };
        let (fc, _) = dense_stack(width, &config.enc_fc, device);
        Ok(Self {
            stages,
            aggregation,
            fc,
            leaky_slope: config.leaky_slope,
            variant: variant_code(config.encoder),
            reduce: reduce_code(config.reduce),
        })
    }

    /// The spherical part: `dis [n, n, B, Cp]`, `rgb [n, n, B, Cx]` -> the tapped maps.
    pub fn spherical_features(&self, dis: Tensor<4>, rgb: Tensor<4>) -> Vec<Tensor<4>> {
        self.traverse(dis, rgb, |_, _| ())
    }

    /// Every spherical block's output (after its PReLU, before any pooling), in stage order, as
    /// `[n, n, B, C]` maps: for inspection and the golden tests against an independent
    /// implementation.
    pub fn stage_maps(&self, dis: Tensor<4>, rgb: Tensor<4>) -> Vec<StageMaps> {
        let mut maps = vec![StageMaps::default(); self.stages.len()];
        self.traverse(dis, rgb, |index, output| {
            let stage = &mut maps[index];
            match output {
                BlockOutput::P(t) => stage.p = Some(t.clone()),
                BlockOutput::X(t) => stage.x = Some(t.clone()),
                BlockOutput::Fusion(t) => stage.fusion = Some(t.clone()),
            }
        });
        maps
    }

    /// Runs the stages, reporting each block's output to `visit(stage index, output)`; returns
    /// the tapped maps.
    fn traverse(
        &self,
        dis: Tensor<4>,
        rgb: Tensor<4>,
        mut visit: impl FnMut(usize, BlockOutput<'_>),
    ) -> Vec<Tensor<4>> {
        let early = self.variant == 1;
        let late = self.variant == 2;
        let (mut p, mut x) = if early {
            (Tensor::cat(vec![dis, rgb.clone()], 3), rgb)
        } else {
            (dis, rgb)
        };
        let mut taps = Vec::new();
        for (index, stage) in self.stages.iter().enumerate() {
            if let Some(fusion) = &stage.fusion {
                let fused = fusion.forward(Tensor::cat(vec![p.clone(), x.clone()], 3));
                visit(index, BlockOutput::Fusion(&fused));
                p = Tensor::cat(vec![p, fused.clone()], 3);
                x = Tensor::cat(vec![x, fused.clone()], 3);
                taps.push(fused);
                continue;
            }
            if let Some(block) = &stage.p {
                p = block.forward(p);
                visit(index, BlockOutput::P(&p));
            }
            if let Some(block) = &stage.x {
                x = block.forward(x);
                visit(index, BlockOutput::X(&x));
            }
            if stage.tap {
                taps.push(if late {
                    Tensor::cat(vec![p.clone(), x.clone()], 3)
                } else {
                    p.clone()
                });
            }
            if let Some(pool) = &stage.pool {
                p = pool.forward(p);
                if !early {
                    x = pool.forward(x);
                }
            }
        }
        taps
    }

    /// `dis [n, n, B, Cp]`, `rgb [n, n, B, Cx]` -> f `[B, D]` and the tapped maps.
    pub fn forward(&self, dis: Tensor<4>, rgb: Tensor<4>) -> EncoderOutput {
        let taps = self.spherical_features(dis, rgb);
        let feature = self.aggregate(&taps);
        EncoderOutput { feature, taps }
    }

    /// The multi-scale aggregation: the tapped maps `[g, g, B, C]` -> f `[B, D]` (one FC per
    /// tap, the reduction, then `fc1`, `fc2`, ...).
    pub fn aggregate(&self, taps: &[Tensor<4>]) -> Tensor<2> {
        let branches: Vec<Tensor<2>> = taps
            .iter()
            .zip(&self.aggregation)
            .map(|(tap, fc)| {
                let [g_lon, g_colat, batch, channels] = tap.dims();
                // Official flatten order: (a * n + b) * C + c, per batch item.
                let flat = tap
                    .clone()
                    .permute([2, 0, 1, 3])
                    .reshape([batch, g_lon * g_colat * channels]);
                leaky_relu(fully_connected(fc, flat), self.leaky_slope)
            })
            .collect();
        let count = branches.len();
        let mut feature = match self.reduce {
            0 => branches
                .into_iter()
                .reduce(|a, b| a.max_pair(b))
                .expect("at least one tap"),
            1 => {
                branches
                    .into_iter()
                    .reduce(|a, b| a + b)
                    .expect("at least one tap")
                    / count as f64
            }
            _ => Tensor::cat(branches, 1),
        };
        for fc in &self.fc {
            feature = leaky_relu(fc.forward(feature), self.leaky_slope);
        }
        feature
    }
}
