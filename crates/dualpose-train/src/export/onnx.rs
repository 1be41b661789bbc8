//! A network as an ONNX graph (built by `dualpose-onnx`), with the metadata a deployment reads,
//! and optionally a *sample*: seeded inputs with the outputs of the Burn forward on them, so that
//! a runtime can be checked against this build (`tests` in the Python package do so with
//! onnxruntime).
//!
//! The network comes from a checkpoint (its kind from `state.json`), or is a preset's seeded
//! initialisation, to check a deployment pipeline before a model is trained.

use std::path::Path;

use burn::prelude::*;
use dualpose_model::iterative::ResidualRefiner;
use dualpose_model::vinet::pointnet::{TsInput, TsNet, TsNetConfig};
use dualpose_model::vinet::{VINet, VINetConfig, VINetInput};
use dualpose_model::{DualPoseNet, DualPoseNetConfig, PoseInput};
use dualpose_onnx::Metadata;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, tensor::TensorView};

use crate::checkpoint;
use crate::error::{Context, Result, TrainError, fail};
use crate::iterative::IterativeState;

/// The models with presets, which `--untrained` exports, by their checkpoint kind.
pub const KINDS: [&str; 3] = ["dualposenet", crate::vinet::KIND, crate::vinet::ts::KIND];

/// The kind the metadata gives DualPoseNet (Iterative)'s second stage (its checkpoints, in the
/// run's `iterative/` folder, record their refiner rather than a kind).
pub const ITERATIVE_KIND: &str = "dualposenet-iterative";

/// Where the network comes from.
#[derive(Debug, Clone, Copy)]
pub enum OnnxSource<'a> {
    /// A checkpoint folder, its `model.bpk`, or a run folder (its newest checkpoint); VI-Net's
    /// translation-and-size network is the run's `ts/` folder, DualPoseNet (Iterative)'s
    /// second stage its `iterative/` folder.
    Checkpoint(&'a Path),
    /// The seeded initial weights of a preset (`kind` one of [`KINDS`], `preset` `paper` or
    /// `small`).
    Untrained {
        /// The model kind.
        kind: &'a str,
        /// The preset.
        preset: &'a str,
        /// The initialisation seed.
        seed: u64,
    },
}

impl<'a> OnnxSource<'a> {
    /// The untrained source of `spec`, `KIND:PRESET` (`dualposenet:paper`), with `seed`.
    pub fn untrained(spec: &'a str, seed: u64) -> Result<Self> {
        let (kind, preset) = spec.split_once(':').ok_or_else(|| {
            TrainError::invalid(format!("--untrained {spec}: expected KIND:PRESET"))
        })?;
        Ok(OnnxSource::Untrained { kind, preset, seed })
    }
}

/// A sample to write beside the graph: `batch` instances of inputs drawn from `seed`, as
/// safetensors `input/<name>` (the graph's input names) and `output/<name>` (the Burn forward's
/// values of the graph's outputs).
#[derive(Debug, Clone, Copy)]
pub struct OnnxSample<'a> {
    /// The safetensors file.
    pub path: &'a Path,
    /// Instances.
    pub batch: usize,
    /// The inputs' seed.
    pub seed: u64,
}

/// What was exported.
#[derive(Debug, Clone, PartialEq)]
pub struct OnnxSummary {
    /// The model kind.
    pub kind: String,
    /// The preset the network matches (`paper`, `small`), or `custom`.
    pub preset: String,
    /// The size of the ONNX file.
    pub bytes: usize,
    /// The metadata written into the model.
    pub metadata: Vec<(String, String)>,
}

impl OnnxSummary {
    /// The line `dualpose export` prints about the model written to `out`.
    pub fn describe(&self, out: &Path) -> String {
        let opset = self
            .metadata
            .iter()
            .find(|(k, _)| k == "opset")
            .map_or("?", |(_, v)| v.as_str());
        format!(
            "wrote the {} network ({}) to {} ({:.1} MB, opset {opset})",
            self.kind,
            self.preset,
            out.display(),
            self.bytes as f64 / 1e6
        )
    }
}

/// A loaded network with its configuration.
enum Network {
    DualPoseNet(Box<DualPoseNet>, DualPoseNetConfig),
    VINet(Box<VINet>, VINetConfig),
    Ts(Box<TsNet>, TsNetConfig),
    Iterative(Box<ResidualRefiner>, Box<IterativeState>),
}

/// Writes the network of `source` to `out` as an ONNX model (atomically), and the `sample`
/// when asked. The network is built on `device` (a CPU device without autodiff is the usual
/// choice; the sample's outputs are that backend's).
pub fn export_onnx(
    source: OnnxSource<'_>,
    out: &Path,
    sample: Option<OnnxSample<'_>>,
    device: &Device,
) -> Result<OnnxSummary> {
    let (network, origin) = load(source, device)?;
    if let (Network::DualPoseNet(m, _), OnnxSource::Checkpoint(path)) = (&network, source)
        && m.takes_objects()
    {
        fail!(Incompatible[path];
            "the network is conditioned on the object index (model.object_input), which the ONNX graph has no input for; export a network without it"
        );
    }
    let (kind, preset) = network.names();
    let metadata = metadata(&network, origin)?;
    let model = match &network {
        Network::DualPoseNet(m, c) => dualpose_onnx::dualposenet_model(m, c, &metadata)?,
        Network::VINet(m, c) => dualpose_onnx::vinet_model(m, c, &metadata)?,
        Network::Ts(m, c) => dualpose_onnx::ts_model(m, c, &metadata)?,
        Network::Iterative(m, _) => dualpose_onnx::iterative_model(m, &metadata)?,
    };
    let bytes = dualpose_onnx::to_bytes(&model)?;
    dualpose_io::write_atomically(out, &bytes)
        .with_context(|| format!("writing {}", out.display()))?;
    if let Some(sample) = sample {
        write_sample(&network, sample, device)?;
    }
    Ok(OnnxSummary {
        kind: kind.to_string(),
        preset: preset.to_string(),
        bytes: bytes.len(),
        metadata: metadata.entries,
    })
}

/// Where the weights came from, for the metadata: (checkpoint folder, step, checksum) or the
/// seed of an initialisation.
enum Origin {
    Checkpoint {
        dir: std::path::PathBuf,
        step: usize,
        checksum: String,
    },
    Seed(u64),
}

fn load(source: OnnxSource<'_>, device: &Device) -> Result<(Network, Origin)> {
    match source {
        OnnxSource::Checkpoint(path) => {
            let dir = checkpoint::resolve(path)?;
            let state: serde_json::Value = checkpoint::read_state_as(&dir)?;
            let kind = if state.get("refiner").is_some() {
                ITERATIVE_KIND
            } else {
                checkpoint::kind_of(&state)
            };
            let (network, step, checksums) = match kind {
                ITERATIVE_KIND => {
                    let (m, s) = crate::iterative::load_refiner(&dir, device)?;
                    let (step, checksums) = (s.step, s.checksums.clone());
                    (
                        Network::Iterative(Box::new(m), Box::new(s)),
                        step,
                        checksums,
                    )
                }
                crate::vinet::KIND => {
                    let (m, s) = crate::vinet::load_vinet(&dir, device)?;
                    let network = Network::VINet(Box::new(m), s.model);
                    (network, s.header.step, s.header.checksums)
                }
                crate::vinet::ts::KIND => {
                    let (m, s) = crate::vinet::ts::load_ts(&dir, device)?;
                    (
                        Network::Ts(Box::new(m), s.model),
                        s.header.step,
                        s.header.checksums,
                    )
                }
                _ => {
                    let (m, s) = checkpoint::load_model(&dir, device)?;
                    (
                        Network::DualPoseNet(Box::new(m), s.model),
                        s.step,
                        s.checksums,
                    )
                }
            };
            let checksum = match checksums.get(checkpoint::MODEL_FILE) {
                Some(c) => c.clone(),
                None => {
                    let path = dir.join(checkpoint::MODEL_FILE);
                    dualpose_io::file_checksum(&path)
                        .with_context(|| format!("reading {}", path.display()))?
                }
            };
            Ok((
                network,
                Origin::Checkpoint {
                    dir,
                    step,
                    checksum,
                },
            ))
        }
        OnnxSource::Untrained { kind, preset, seed } => {
            Ok((untrained(kind, preset, seed, device)?, Origin::Seed(seed)))
        }
    }
}

fn untrained(kind: &str, preset: &str, seed: u64, device: &Device) -> Result<Network> {
    let unknown = || {
        TrainError::invalid(format!(
            "unknown preset {preset:?} (expected \"paper\" or \"small\")"
        ))
    };
    Ok(match kind {
        "dualposenet" => {
            let c = DualPoseNetConfig::preset(preset).ok_or_else(unknown)?;
            Network::DualPoseNet(Box::new(c.init_seeded(seed, device)?), c)
        }
        k if k == crate::vinet::KIND => {
            let c = VINetConfig::preset(preset).ok_or_else(unknown)?;
            Network::VINet(Box::new(c.init_seeded(seed, device)?), c)
        }
        k if k == crate::vinet::ts::KIND => {
            let c = TsNetConfig::preset(preset).ok_or_else(unknown)?;
            Network::Ts(Box::new(c.init_seeded(seed, device)?), c)
        }
        other => fail!(
            "unknown model kind {other:?} (expected one of {})",
            KINDS.join(", ")
        ),
    })
}

impl Network {
    /// The kind and the preset the configuration matches.
    fn names(&self) -> (&'static str, &'static str) {
        let preset = |paper: bool, small: bool| match (paper, small) {
            (true, _) => "paper",
            (_, true) => "small",
            _ => "custom",
        };
        match self {
            Network::DualPoseNet(_, c) => (
                "dualposenet",
                preset(
                    *c == DualPoseNetConfig::paper(),
                    *c == DualPoseNetConfig::small(),
                ),
            ),
            Network::VINet(_, c) => (
                crate::vinet::KIND,
                preset(*c == VINetConfig::paper(), *c == VINetConfig::small()),
            ),
            Network::Ts(_, c) => (
                crate::vinet::ts::KIND,
                preset(*c == TsNetConfig::paper(), *c == TsNetConfig::small()),
            ),
            Network::Iterative(..) => (ITERATIVE_KIND, "custom"),
        }
    }
}

/// The model's metadata: kind, preset, grid, class names, version, where the weights came from,
/// and the inputs' layout.
fn metadata(network: &Network, origin: Origin) -> Result<Metadata> {
    let (kind, preset) = network.names();
    let mut m = Metadata::default()
        .with("kind", kind)
        .with("preset", preset)
        .with("version", env!("CARGO_PKG_VERSION"))
        .with("opset", dualpose_onnx::OPSET.to_string());
    let classes = match &origin {
        Origin::Checkpoint { dir, .. } => checkpoint::run_classes(dir)?,
        Origin::Seed(_) => dualpose_geometry::datasets::Dataset::Nocs.labels(),
    };
    m = match origin {
        Origin::Checkpoint {
            dir,
            step,
            checksum,
        } => m
            .with("checkpoint", dir.display().to_string())
            .with("checkpoint_step", step.to_string())
            .with("checkpoint_checksum", format!("xxh3:{checksum}")),
        Origin::Seed(seed) => m.with("checkpoint", format!("untrained (seed {seed})")),
    };
    let quoted: Vec<String> = classes.iter().map(|(_, c)| format!("{c:?}")).collect();
    m = m.with("class_names", format!("[{}]", quoted.join(", ")));
    Ok(match network {
        Network::DualPoseNet(_, c) => m
            .with("grid", c.grid.to_string())
            .with("points", c.n_points.to_string())
            .with(
                "input_layout",
                "dis [batch, n_lon, n_colat, 1] and rgb [batch, n_lon, n_colat, 3]: dualpose's \
                 spherical maps of the centred points (batch-major); points [batch, N, 3]: \
                 centred points, flipped camera frame (-x, -y, z), metres",
            ),
        Network::VINet(_, c) => m.with("grid", c.grid.to_string()).with(
            "input_layout",
            "dis [batch, 1, n, n] and rgb [batch, 3, n, n]: VI-Net's maps (rows colatitude, \
             columns azimuth) of the points normalised by the translation-and-size estimate",
        ),
        Network::Iterative(_, state) => m
            .with(
                "points",
                state.input_points.map_or("any".into(), |p| p.to_string()),
            )
            .with("iterations", state.iterations.to_string())
            .with(
                "input_layout",
                "points [batch, N, 3]: the observed points in the current estimate's object frame \
                 divided by its box diagonal; feature [batch, D]: the first stage's pose feature",
            ),
        Network::Ts(_, c) => m.with("classes", c.classes.to_string()).with(
            "input_layout",
            "the fields of dualpose's TsInput: points, features, classes, the groupings and \
             propagations its neighbourhood searches compute",
        ),
    })
}

/// One tensor of a graph on the host (an input, or in a sample an output too): its name in the
/// graph, its shape and values.
#[derive(Debug, Clone, PartialEq)]
pub struct GraphInput {
    /// The graph input's name (`points`, `grouping.0.1.rows`, ...).
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its values, row-major.
    pub values: GraphValues,
}

/// The values of a [`GraphInput`].
#[derive(Debug, Clone, PartialEq)]
pub enum GraphValues {
    /// float32.
    F32(Vec<f32>),
    /// int64 (rows, classes).
    I64(Vec<i64>),
}

/// The inputs of VI-Net's translation-and-size graph for instances `points[i]` (centred by
/// their mean, flipped frame, metres) with `colours[i]` (`rgb / 255`) of 0-based category
/// `classes[i]`: the neighbourhoods `TsInput::new` computes on the host (farthest points, ball
/// query, three nearest), which the graph takes as inputs (`docs/deployment.md`).
pub fn ts_graph_inputs(
    config: &TsNetConfig,
    points: &[Vec<[f32; 3]>],
    colours: &[Vec<[f32; 3]>],
    classes: &[usize],
    device: &Device,
) -> Result<Vec<GraphInput>> {
    let input = TsInput::new(config, points, colours, classes, device)?;
    input_tensors(&input)
}

/// The fields of `input` as tensors named as the graph's inputs.
fn input_tensors(input: &TsInput) -> Result<Vec<GraphInput>> {
    let mut named = vec![
        float_tensor("points", input.points.clone())?,
        float_tensor("features", input.features.clone())?,
        int_tensor("classes", input.classes.clone())?,
    ];
    for (l, pair) in input.groupings.iter().enumerate() {
        for (s, grouping) in pair.iter().enumerate() {
            let (rows, offsets) = dualpose_onnx::ts::grouping_names(l, s);
            named.push(int_tensor(&rows, grouping.rows.clone())?);
            named.push(float_tensor(&offsets, grouping.offsets.clone())?);
        }
    }
    for (l, p) in input.propagations.iter().enumerate() {
        let (rows, weights) = dualpose_onnx::ts::propagation_names(l);
        named.push(int_tensor(&rows, p.rows.clone())?);
        named.push(float_tensor(&weights, p.weights.clone())?);
    }
    Ok(named)
}

impl GraphInput {
    fn prefixed(self, prefix: &str) -> Self {
        Self {
            name: format!("{prefix}{}", self.name),
            ..self
        }
    }

    /// Its values as little-endian bytes with their safetensors type.
    fn bytes(&self) -> (Dtype, Vec<u8>) {
        match &self.values {
            GraphValues::F32(v) => (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            GraphValues::I64(v) => (Dtype::I64, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        }
    }
}

fn float_tensor<const D: usize>(name: &str, t: Tensor<D>) -> Result<GraphInput> {
    let shape = t.dims().to_vec();
    let values = t
        .into_data()
        .try_to_vec_as::<f32>()
        .map_err(|e| TrainError::invalid(format!("reading {name}: {e:?}")))?;
    Ok(GraphInput {
        name: name.to_string(),
        shape,
        values: GraphValues::F32(values),
    })
}

fn int_tensor<const D: usize>(name: &str, t: Tensor<D, Int>) -> Result<GraphInput> {
    let shape = t.dims().to_vec();
    let values = t
        .into_data()
        .try_to_vec_as::<i64>()
        .map_err(|e| TrainError::invalid(format!("reading {name}: {e:?}")))?;
    Ok(GraphInput {
        name: name.to_string(),
        shape,
        values: GraphValues::I64(values),
    })
}

fn uniform(rng: &mut ChaCha8Rng, count: usize, low: f32, high: f32) -> Vec<f32> {
    (0..count).map(|_| rng.random_range(low..high)).collect()
}

/// Writes the sample of `network`: seeded inputs and the Burn forward's outputs.
fn write_sample(network: &Network, sample: OnnxSample<'_>, device: &Device) -> Result<()> {
    if sample.batch == 0 {
        fail!("the sample needs at least one instance");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(sample.seed);
    let tensors = match network {
        Network::DualPoseNet(m, c) => dualposenet_sample(m, c, sample.batch, &mut rng, device)?,
        Network::VINet(m, c) => vinet_sample(m, c, sample.batch, &mut rng, device)?,
        Network::Ts(m, c) => ts_sample(m, c, sample.batch, &mut rng, device)?,
        Network::Iterative(m, s) => iterative_sample(m, s, sample.batch, &mut rng, device)?,
    };
    let encoded: Vec<(Dtype, Vec<u8>)> = tensors.iter().map(GraphInput::bytes).collect();
    let views = tensors
        .iter()
        .zip(&encoded)
        .map(|(t, (dtype, bytes))| {
            TensorView::new(*dtype, t.shape.clone(), bytes)
                .map(|v| (t.name.clone(), v))
                .map_err(|e| TrainError::invalid(format!("sample tensor {}: {e}", t.name)))
        })
        .collect::<Result<Vec<_>>>()?;
    let bytes = safetensors::serialize(views, None)
        .map_err(|e| TrainError::invalid(format!("encoding the sample: {e}")))?;
    dualpose_io::write_atomically(sample.path, &bytes)
        .with_context(|| format!("writing {}", sample.path.display()))
}

fn dualposenet_sample(
    model: &DualPoseNet,
    c: &DualPoseNetConfig,
    b: usize,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<Vec<GraphInput>> {
    let n = c.grid;
    let tensor = |values: Vec<f32>, shape: [usize; 4]| -> Tensor<4> {
        Tensor::from_data(TensorData::new(values, shape), device)
    };
    let dis = tensor(
        uniform(rng, b * n * n * c.p_channels, 0.0, 1.0),
        [b, n, n, c.p_channels],
    );
    let rgb = tensor(
        uniform(rng, b * n * n * c.x_channels, 0.0, 1.0),
        [b, n, n, c.x_channels],
    );
    let points: Tensor<3> = Tensor::from_data(
        TensorData::new(
            uniform(rng, b * c.n_points * 3, -0.1, 0.1),
            [b, c.n_points, 3],
        ),
        device,
    );
    let mut named = vec![
        float_tensor("input/dis", dis.clone())?,
        float_tensor("input/rgb", rgb.clone())?,
    ];
    if model.implicit.is_some() {
        named.push(float_tensor("input/points", points.clone())?);
    }
    let out = model.forward(PoseInput::from_batch_major(dis, rgb, points));
    named.push(float_tensor("output/quaternion", out.quaternion)?);
    named.push(float_tensor("output/translation", out.translation)?);
    named.push(float_tensor("output/size", out.size)?);
    named.push(float_tensor("output/feature", out.feature)?);
    if let Some(canonical) = out.canonical {
        named.push(float_tensor("output/canonical", canonical)?);
    }
    Ok(named)
}

fn vinet_sample(
    model: &VINet,
    c: &VINetConfig,
    b: usize,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<Vec<GraphInput>> {
    let n = c.grid;
    let map = |rng: &mut ChaCha8Rng, channels: usize| -> Tensor<4> {
        let values = uniform(rng, b * channels * n * n, 0.0, 1.0);
        Tensor::from_data(TensorData::new(values, [b, channels, n, n]), device)
    };
    let dis = map(rng, c.dis_channels);
    let rgb = map(rng, c.rgb_channels);
    let mut named = vec![
        float_tensor("input/dis", dis.clone())?,
        float_tensor("input/rgb", rgb.clone())?,
    ];
    let out = model.forward(VINetInput { dis, rgb }, None);
    let bins: Vec<i64> = out
        .bins
        .iter()
        .flat_map(|v| [v.azimuth as i64, v.colatitude as i64])
        .collect();
    let bins = Tensor::<2, Int>::from_data(TensorData::new(bins, [b, 2]), device);
    named.push(float_tensor("output/rotation", out.rotation)?);
    named.push(float_tensor("output/azimuth_logits", out.azimuth_logits)?);
    named.push(float_tensor(
        "output/colatitude_logits",
        out.colatitude_logits,
    )?);
    named.push(float_tensor("output/viewpoint", out.viewpoint)?);
    named.push(float_tensor("output/in_plane", out.in_plane)?);
    named.push(int_tensor("output/bins", bins)?);
    Ok(named)
}

fn ts_sample(
    model: &TsNet,
    c: &TsNetConfig,
    b: usize,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<Vec<GraphInput>> {
    // Twice the first level's centres, as many as the official 1,024 for the paper network.
    let n = 2 * c.centres.first().copied().unwrap_or(1);
    let mut points = Vec::with_capacity(b);
    let mut colours = Vec::with_capacity(b);
    for _ in 0..b {
        let raw: Vec<[f32; 3]> = (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(-0.1f32..0.1)))
            .collect();
        let mean: [f32; 3] =
            std::array::from_fn(|a| raw.iter().map(|p| p[a]).sum::<f32>() / n as f32);
        points.push(
            raw.iter()
                .map(|p| std::array::from_fn(|a| p[a] - mean[a]))
                .collect(),
        );
        colours.push(
            (0..n)
                .map(|_| std::array::from_fn(|_| rng.random_range(0.0f32..1.0)))
                .collect(),
        );
    }
    let classes: Vec<usize> = (0..b).map(|_| rng.random_range(0..c.classes)).collect();
    let input = TsInput::new(c, &points, &colours, &classes, device)?;
    let mut named: Vec<GraphInput> = input_tensors(&input)?
        .into_iter()
        .map(|t| t.prefixed("input/"))
        .collect();
    let out = model.forward(&input);
    named.push(float_tensor("output/translation", out.translation)?);
    named.push(float_tensor("output/size", out.size)?);
    Ok(named)
}

fn iterative_sample(
    model: &ResidualRefiner,
    state: &IterativeState,
    b: usize,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<Vec<GraphInput>> {
    let n = state.input_points.unwrap_or(500);
    let d = state.refiner.feature_dim;
    let points: Tensor<3> = Tensor::from_data(
        TensorData::new(uniform(rng, b * n * 3, -0.5, 0.5), [b, n, 3]),
        device,
    );
    let feature: Tensor<2> = Tensor::from_data(
        TensorData::new(uniform(rng, b * d, 0.0, 1.0), [b, d]),
        device,
    );
    let mut named = vec![
        float_tensor("input/points", points.clone())?,
        float_tensor("input/feature", feature.clone())?,
    ];
    let (rotation, translation) = model.forward(points, feature);
    named.push(float_tensor("output/delta_rotation", rotation)?);
    named.push(float_tensor("output/delta_translation", translation)?);
    Ok(named)
}
