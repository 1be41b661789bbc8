//! DualPoseNet: encoder, explicit decoder, implicit decoder.

use burn::module::{ModuleVisitor, Param};
use burn::prelude::*;
use dualpose_sphere::layout;

use crate::ModelError;
use crate::config::DualPoseNetConfig;
use crate::decoder::{ExplicitDecoder, ImplicitDecoder};
use crate::encoder::PoseEncoder;

/// A batch of network inputs.
#[derive(Debug, Clone)]
pub struct PoseInput {
    /// Distance maps `[n_lon, n_colat, B, Cp]`.
    pub dis: Tensor<4>,
    /// Colour maps `[n_lon, n_colat, B, Cx]`.
    pub rgb: Tensor<4>,
    /// Centred points `[B, N, 3]` (metres, flipped frame).
    pub points: Tensor<3>,
}

impl PoseInput {
    /// From the loaders' batch-major maps `[B, n_lon, n_colat, C]`.
    pub fn from_batch_major(dis: Tensor<4>, rgb: Tensor<4>, points: Tensor<3>) -> Self {
        Self {
            dis: layout::from_batch_major(dis),
            rgb: layout::from_batch_major(rgb),
            points,
        }
    }

    /// Several inputs as one batch, in order (their grids, channels and point counts must
    /// agree). One input is returned as it is.
    ///
    /// # Panics
    /// When `inputs` is empty.
    pub fn cat(mut inputs: Vec<PoseInput>) -> Self {
        if inputs.len() == 1 {
            return inputs.swap_remove(0);
        }
        let mut dis = Vec::with_capacity(inputs.len());
        let mut rgb = Vec::with_capacity(inputs.len());
        let mut points = Vec::with_capacity(inputs.len());
        for input in inputs {
            dis.push(input.dis);
            rgb.push(input.rgb);
            points.push(input.points);
        }
        Self {
            dis: Tensor::cat(dis, 2),
            rgb: Tensor::cat(rgb, 2),
            points: Tensor::cat(points, 0),
        }
    }

    /// Batch size.
    pub fn batch(&self) -> usize {
        self.points.dims()[0]
    }
}

/// Network outputs.
#[derive(Debug, Clone)]
pub struct PoseOutput {
    /// Unit quaternion (w, x, y, z) of the camera-to-object rotation, `[B, 4]`.
    pub quaternion: Tensor<2>,
    /// Translation relative to the centroid, `[B, 3]`.
    pub translation: Tensor<2>,
    /// Metric size, `[B, 3]`.
    pub size: Tensor<2>,
    /// Canonical coordinates per point, `[B, N, 3]`; `None` without an implicit decoder.
    pub canonical: Option<Tensor<3>>,
    /// The pose feature f, `[B, D]`.
    pub feature: Tensor<2>,
}

/// DualPoseNet.
#[derive(Module, Debug)]
pub struct DualPoseNet {
    /// Phi.
    pub encoder: PoseEncoder,
    /// Psi_exp.
    pub explicit: ExplicitDecoder,
    /// Psi_im.
    pub implicit: Option<ImplicitDecoder>,
}

impl DualPoseNetConfig {
    /// Builds the network with the official initialisation (seed the device for
    /// reproducibility).
    pub fn init(&self, device: &Device) -> Result<DualPoseNet, ModelError> {
        Ok(DualPoseNet {
            encoder: PoseEncoder::new(self, device)?,
            explicit: ExplicitDecoder::new(self, device),
            implicit: ImplicitDecoder::new(self, device),
        })
    }

    /// Builds the network with weights drawn from `seed` on the host, whatever `device` is, so
    /// that one seed gives one network on every backend: the weights are drawn on the CPU
    /// backend (flex, else ndarray) in the order of the module's parameters, then moved to
    /// `device` (tracked for gradients when `device` is an autodiff device). In a build without
    /// a CPU backend they are drawn on `device` itself.
    pub fn init_seeded(&self, seed: u64, device: &Device) -> Result<DualPoseNet, ModelError> {
        init_on_host(seed, device, |host| self.init(host))
    }
}

/// Builds a module with `build` on the CPU backend (flex, else ndarray; autodiff when `device`
/// is) seeded with `seed`, draws every parameter there in the module's order, then moves it to
/// `device`: one seed gives one set of weights on every backend. Without a CPU backend in the
/// build, `build` runs on `device` itself.
///
/// The backend's generator is process-wide, so the seeding and the draws hold one lock: two
/// modules initialised at once on different threads (two trainings in one process) each get
/// the weights of their own seed.
pub fn init_on_host<M: Module>(
    seed: u64,
    device: &Device,
    build: impl FnOnce(&Device) -> Result<M, ModelError>,
) -> Result<M, ModelError> {
    let _draws = draws();
    let Some(host) = host_device() else {
        device.seed(seed);
        return build(device);
    };
    let host = if device.is_autodiff() {
        host.autodiff()
    } else {
        host
    };
    host.seed(seed);
    let module = build(&host)?;
    // Parameters initialise lazily, and a lazy one moved to another device would draw its
    // values there: draw them all here first.
    module.visit(&mut Materialise);
    Ok(module.fork(device))
}

/// The lock every draw from the backends' process-wide generator holds: seeded initialisation
/// ([`init_on_host`]) and the throwaway draws of a module built to load a checkpoint into
/// ([`init_for_loading`]).
fn draws() -> std::sync::MutexGuard<'static, ()> {
    static SEEDED_DRAWS: std::sync::Mutex<()> = std::sync::Mutex::new(());
    // A panic elsewhere while holding the lock leaves no state behind it to protect.
    SEEDED_DRAWS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Builds a module whose weights a checkpoint is about to replace, holding the lock of
/// [`init_on_host`]: the weights its constructor draws (some eagerly, from the backend's
/// process-wide generator) then never fall between another thread's seeding and its draws, so
/// loading a checkpoint while another thread initialises a seeded network leaves that network
/// the weights of its seed.
pub fn init_for_loading<M>(build: impl FnOnce() -> Result<M, ModelError>) -> Result<M, ModelError> {
    let _draws = draws();
    build()
}

/// The CPU device initial weights are drawn on.
fn host_device() -> Option<Device> {
    #[cfg(feature = "flex")]
    return Some(Device::flex());
    #[cfg(all(feature = "ndarray", not(feature = "flex")))]
    #[allow(deprecated)]
    return Some(Device::ndarray());
    #[allow(unreachable_code)]
    None
}

/// Initialises every lazy parameter it visits.
struct Materialise;

impl ModuleVisitor for Materialise {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let _ = param.val();
    }
}

impl DualPoseNet {
    /// Checks that the input shapes fit the network.
    pub fn check_input(
        &self,
        config: &DualPoseNetConfig,
        input: &PoseInput,
    ) -> Result<(), ModelError> {
        let [a, b, batch, cp] = input.dis.dims();
        let [a2, b2, batch2, cx] = input.rgb.dims();
        let [batch3, _, three] = input.points.dims();
        if a != config.grid || b != config.grid || a2 != config.grid || b2 != config.grid {
            return Err(ModelError::Shape(format!(
                "maps are {a}x{b} and {a2}x{b2}, the network expects {0}x{0}",
                config.grid
            )));
        }
        if cp != config.p_channels || cx != config.x_channels {
            return Err(ModelError::Shape(format!(
                "map channels are {cp} and {cx}, expected {} and {}",
                config.p_channels, config.x_channels
            )));
        }
        if batch != batch2 || batch != batch3 {
            return Err(ModelError::Shape(format!(
                "batch sizes differ: {batch}, {batch2}, {batch3}"
            )));
        }
        if three != 3 {
            return Err(ModelError::Shape(format!(
                "points have {three} coordinates, expected 3"
            )));
        }
        Ok(())
    }

    /// The encoder and the explicit decoder only (`canonical` is `None`): what the passes of
    /// inference need, without the per-point implicit decoder.
    pub fn forward_explicit(&self, input: PoseInput) -> PoseOutput {
        let encoded = self.encoder.forward(input.dis, input.rgb);
        let (quaternion, translation, size) = self.explicit.forward(encoded.feature.clone());
        PoseOutput {
            quaternion,
            translation,
            size,
            canonical: None,
            feature: encoded.feature,
        }
    }

    /// The implicit decoder alone: points `[B, N, 3]` and features f `[B, D]` -> canonical
    /// coordinates `[B, N, 3]`; `None` without the decoder.
    pub fn canonical(&self, points: Tensor<3>, feature: Tensor<2>) -> Option<Tensor<3>> {
        self.implicit.as_ref().map(|d| d.forward(points, feature))
    }

    /// Runs the network: [`DualPoseNet::forward_explicit`], then the implicit decoder on the
    /// same feature.
    pub fn forward(&self, input: PoseInput) -> PoseOutput {
        let points = input.points.clone();
        let mut output = self.forward_explicit(input);
        output.canonical = self.canonical(points, output.feature.clone());
        output
    }
}
