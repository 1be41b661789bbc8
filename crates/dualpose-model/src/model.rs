//! DualPoseNet: encoder, explicit decoder, implicit decoder.

use burn::module::{ModuleVisitor, Param};
use burn::nn::Linear;
use burn::prelude::*;
use dualpose_sphere::layout;

use crate::ModelError;
use crate::config::{DualPoseNetConfig, ObjectInput};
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
    /// The object index of each instance `[B]` (its label value: YCB-Video class index,
    /// LineMOD object id), which a network with an object input reads; `None` where unknown.
    pub objects: Option<Tensor<1, Int>>,
}

impl PoseInput {
    /// From the loaders' batch-major maps `[B, n_lon, n_colat, C]`, without object indices.
    pub fn from_batch_major(dis: Tensor<4>, rgb: Tensor<4>, points: Tensor<3>) -> Self {
        Self {
            dis: layout::from_batch_major(dis),
            rgb: layout::from_batch_major(rgb),
            points,
            objects: None,
        }
    }

    /// The input with the object index of each instance.
    pub fn with_objects(mut self, objects: &[u8]) -> Self {
        let device = self.points.device();
        let ids: Vec<i64> = objects.iter().map(|&o| i64::from(o)).collect();
        self.objects = Some(Tensor::from_data(
            TensorData::new(ids, [objects.len()]),
            &device,
        ));
        self
    }

    /// The input on `device`.
    pub fn to_device(self, device: &Device) -> Self {
        Self {
            dis: self.dis.to_device(device),
            rgb: self.rgb.to_device(device),
            points: self.points.to_device(device),
            objects: self.objects.map(|o| o.to_device(device)),
        }
    }

    /// Instances `at..at + size`.
    pub fn narrow(&self, at: usize, size: usize) -> Self {
        Self {
            dis: self.dis.clone().narrow(2, at, size),
            rgb: self.rgb.clone().narrow(2, at, size),
            points: self.points.clone().narrow(0, at, size),
            objects: self.objects.clone().map(|o| o.narrow(0, at, size)),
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
        let mut objects = Some(Vec::with_capacity(inputs.len()));
        for input in inputs {
            dis.push(input.dis);
            rgb.push(input.rgb);
            points.push(input.points);
            objects = objects.zip(input.objects).map(|(mut all, o)| {
                all.push(o);
                all
            });
        }
        Self {
            dis: Tensor::cat(dis, 2),
            rgb: Tensor::cat(rgb, 2),
            points: Tensor::cat(points, 0),
            objects: objects.map(|o| Tensor::cat(o, 0)),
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
    /// The object embedding (`[objects, D]`, no bias) added to f, with
    /// [`ObjectInput::Embedding`].
    pub object_embedding: Option<Linear>,
    /// Object indices the network tells apart (0 without an object input).
    pub objects: usize,
}

impl DualPoseNetConfig {
    /// Builds the network with the official initialisation (seed the device for
    /// reproducibility).
    pub fn init(&self, device: &Device) -> Result<DualPoseNet, ModelError> {
        self.check_objects()?;
        Ok(DualPoseNet {
            encoder: PoseEncoder::new(self, device)?,
            explicit: ExplicitDecoder::new(self, device),
            implicit: ImplicitDecoder::new(self, device),
            object_embedding: (self.object_input == ObjectInput::Embedding).then(|| {
                crate::encoder::dense(
                    self.objects,
                    self.feature_dim(),
                    self.objects,
                    false,
                    device,
                )
            }),
            objects: match self.object_input {
                ObjectInput::None => 0,
                _ => self.objects,
            },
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
        self.check_objects(input)
    }

    /// Whether the network reads the object index ([`PoseInput::objects`]).
    pub fn takes_objects(&self) -> bool {
        self.objects > 0
    }

    /// Checks the object indices of `input` against the network: present, one per instance and
    /// in `0..objects`, when the network reads them.
    pub fn check_objects(&self, input: &PoseInput) -> Result<(), ModelError> {
        if !self.takes_objects() {
            return Ok(());
        }
        let Some(objects) = &input.objects else {
            return Err(ModelError::Object(
                "the network is conditioned on the object index and the input has none".into(),
            ));
        };
        let [count] = objects.dims();
        if count != input.batch() {
            return Err(ModelError::Object(format!(
                "{count} object indices for {} instances",
                input.batch()
            )));
        }
        let ids = objects
            .clone()
            .into_data()
            .try_to_vec_as::<i64>()
            .unwrap_or_default();
        ids.into_iter()
            .try_for_each(|id| self.check_object_index(id))
    }

    /// Checks one object index against the network's `0..objects`.
    pub fn check_object_index(&self, id: i64) -> Result<(), ModelError> {
        if id < 0 || id as usize >= self.objects {
            return Err(ModelError::Object(format!(
                "object index {id} is outside the network's 0..{}",
                self.objects
            )));
        }
        Ok(())
    }

    /// The one-hot rows `[B, objects]` of the object indices `objects`, when the network reads
    /// them.
    ///
    /// # Panics
    /// When the network reads object indices and there are none ([`Self::check_objects`]).
    fn object_rows(&self, objects: Option<&Tensor<1, Int>>) -> Option<Tensor<2>> {
        if !self.takes_objects() {
            return None;
        }
        let ids = objects
            .cloned()
            .expect("an object-conditioned network needs PoseInput::objects (check_objects)");
        let device = ids.device();
        Some(Tensor::eye(self.objects, &device).select(0, ids))
    }

    /// The one-hot rows the per-object heads read (none with an embedding or no object input).
    fn head_rows(&self, objects: Option<&Tensor<1, Int>>) -> Option<Tensor<2>> {
        match self.object_embedding {
            Some(_) => None,
            None => self.object_rows(objects),
        }
    }

    /// The encoder and the explicit decoder only (`canonical` is `None`): what the passes of
    /// inference need, without the per-point implicit decoder. With an object embedding,
    /// [`PoseOutput::feature`] is f with the object's vector added (what both decoders read).
    ///
    /// # Panics
    /// When the network reads object indices and `input` has none ([`Self::check_objects`]).
    pub fn forward_explicit(&self, input: PoseInput) -> PoseOutput {
        let objects = self.object_rows(input.objects.as_ref());
        let encoded = self.encoder.forward(input.dis, input.rgb);
        let feature = match (&self.object_embedding, objects) {
            (Some(embedding), Some(rows)) => encoded.feature + embedding.forward(rows),
            _ => encoded.feature,
        };
        let heads = self.head_rows(input.objects.as_ref());
        let (quaternion, translation, size) =
            self.explicit.forward(feature.clone(), heads.as_ref());
        PoseOutput {
            quaternion,
            translation,
            size,
            canonical: None,
            feature,
        }
    }

    /// The implicit decoder alone: points `[B, N, 3]`, features f `[B, D]` (as
    /// [`PoseOutput::feature`]) and the object indices `[B]` (read by a network with per-object
    /// heads) -> canonical coordinates `[B, N, 3]`; `None` without the decoder.
    ///
    /// # Panics
    /// As [`Self::forward_explicit`].
    pub fn canonical(
        &self,
        points: Tensor<3>,
        feature: Tensor<2>,
        objects: Option<&Tensor<1, Int>>,
    ) -> Option<Tensor<3>> {
        let heads = self.head_rows(objects);
        self.implicit
            .as_ref()
            .map(|d| d.forward(points, feature, heads.as_ref()))
    }

    /// Runs the network: [`DualPoseNet::forward_explicit`], then the implicit decoder on the
    /// same feature.
    ///
    /// # Panics
    /// As [`Self::forward_explicit`].
    pub fn forward(&self, input: PoseInput) -> PoseOutput {
        let points = input.points.clone();
        let objects = input.objects.clone();
        let mut output = self.forward_explicit(input);
        output.canonical = self.canonical(points, output.feature.clone(), objects.as_ref());
        output
    }
}
