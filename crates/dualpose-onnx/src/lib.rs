//! The trained networks as ONNX graphs, for inference runtimes (onnxruntime, TensorRT,
//! OpenVINO) outside Burn.
//!
//! Every network of the project is plain tensor algebra, so each exports exactly:
//! - [`dualposenet`]: DualPoseNet (the spherical harmonic transforms are products with constant
//!   tables; both decoders);
//! - [`vinet`]: VI-Net's rotation network, the viewpoint chosen in the graph and the resampling
//!   tables of every viewpoint stored as constants;
//! - [`ts`]: VI-Net's translation-and-size network, with its neighbourhood searches as inputs;
//! - [`iterative`]: DualPoseNet (Iterative)'s residual refiner, one iteration.
//!
//! The graphs use opset [`OPSET`] and IR version [`IR_VERSION`], every batch dimension is
//! dynamic, and [`Metadata`] is stored in the model's `metadata_props`. What stays outside the
//! graph (the spherical-map binning, the outlier filtering, the pose assembly) is the
//! deployment contract of `docs/deployment.md`.
//!
//! The messages come from the `onnx-protobuf` crate (generated from the official `onnx.proto`);
//! [`graph::Graph`] is the builder the three exporters share.

pub mod dualposenet;
pub mod graph;
pub mod iterative;
pub mod ts;
pub mod vinet;

use onnx_protobuf::{ModelProto, OperatorSetIdProto, StringStringEntryProto};
use protobuf::Message;

/// The operator set the graphs use (onnxruntime 1.12 and later, TensorRT 8.5 and later).
pub const OPSET: i64 = 17;
/// The IR version of opset 17.
pub const IR_VERSION: i64 = 8;

/// What went wrong while exporting.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// A weight could not be read from the network.
    #[error("reading a weight: {0}")]
    Read(String),
    /// The network does not have the shape the exporter expects.
    #[error("the network: {0}")]
    Model(String),
    /// The model could not be encoded.
    #[error("encoding the ONNX model: {0}")]
    Encode(String),
}

/// The facts stored in the model's `metadata_props`, as key-value pairs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Metadata {
    /// The pairs, in order (`kind`, `preset`, `grid`, `class_names`, `version`,
    /// `checkpoint_checksum`, ...).
    pub entries: Vec<(String, String)>,
}

impl Metadata {
    /// Adds `key = value`.
    pub fn with(mut self, key: &str, value: impl Into<String>) -> Self {
        self.entries.push((key.to_string(), value.into()));
        self
    }
}

/// The finished model: `graph` with the opset, producer and `metadata`.
pub fn model(graph: graph::Graph, name: &str, metadata: &Metadata) -> ModelProto {
    let mut m = ModelProto::new();
    m.ir_version = IR_VERSION;
    let mut opset = OperatorSetIdProto::new();
    opset.domain = String::new();
    opset.version = OPSET;
    m.opset_import.push(opset);
    m.producer_name = "dualpose".into();
    m.producer_version = env!("CARGO_PKG_VERSION").into();
    m.graph = Some(graph.finish(name)).into();
    m.metadata_props = metadata
        .entries
        .iter()
        .map(|(k, v)| {
            let mut e = StringStringEntryProto::new();
            e.key = k.clone();
            e.value = v.clone();
            e
        })
        .collect();
    m
}

/// The serialised bytes of `model`.
pub fn to_bytes(model: &ModelProto) -> Result<Vec<u8>, OnnxError> {
    model
        .write_to_bytes()
        .map_err(|e| OnnxError::Encode(e.to_string()))
}

/// Parses a serialised ONNX model.
pub fn from_bytes(bytes: &[u8]) -> Result<ModelProto, OnnxError> {
    ModelProto::parse_from_bytes(bytes).map_err(|e| OnnxError::Encode(e.to_string()))
}

/// Checks how `model`'s graph is wired, as `onnx.checker` would: every name is produced once
/// (an input, an initializer or one node output), every node reads only names produced
/// before it, and every graph output is produced.
pub fn check_wiring(model: &ModelProto) -> Result<(), OnnxError> {
    let graph = model
        .graph
        .as_ref()
        .ok_or_else(|| OnnxError::Model("the model has no graph".into()))?;
    let mut known = std::collections::HashSet::new();
    let define = |known: &mut std::collections::HashSet<String>, name: &str, what: &str| {
        if known.insert(name.to_string()) {
            Ok(())
        } else {
            Err(OnnxError::Model(format!(
                "{what} {name:?} is defined twice"
            )))
        }
    };
    for input in &graph.input {
        define(&mut known, &input.name, "input")?;
    }
    for init in &graph.initializer {
        define(&mut known, &init.name, "initializer")?;
    }
    for node in &graph.node {
        if let Some(missing) = node
            .input
            .iter()
            .find(|i| !i.is_empty() && !known.contains(*i))
        {
            return Err(OnnxError::Model(format!(
                "node {} ({}) reads {missing:?} before it is produced",
                node.name, node.op_type
            )));
        }
        for out in &node.output {
            define(&mut known, out, "node output")?;
        }
    }
    for out in &graph.output {
        if !known.contains(&out.name) {
            return Err(OnnxError::Model(format!(
                "output {:?} is never produced",
                out.name
            )));
        }
    }
    Ok(())
}

/// The model of the graph `build` makes, called `name`, with `metadata`.
fn built(
    name: &str,
    metadata: &Metadata,
    build: impl FnOnce(&mut graph::Graph) -> Result<(), OnnxError>,
) -> Result<ModelProto, OnnxError> {
    let mut g = graph::Graph::default();
    build(&mut g)?;
    Ok(model(g, name, metadata))
}

/// DualPoseNet's model ([`dualposenet::build`]).
pub fn dualposenet_model(
    model: &dualpose_model::DualPoseNet,
    config: &dualpose_model::DualPoseNetConfig,
    metadata: &Metadata,
) -> Result<ModelProto, OnnxError> {
    built("dualposenet", metadata, |g| {
        dualposenet::build(g, model, config)
    })
}

/// VI-Net's rotation network's model ([`vinet::build`]).
pub fn vinet_model(
    model: &dualpose_model::vinet::VINet,
    config: &dualpose_model::vinet::VINetConfig,
    metadata: &Metadata,
) -> Result<ModelProto, OnnxError> {
    built("vinet", metadata, |g| vinet::build(g, model, config))
}

/// VI-Net's translation-and-size network's model ([`ts::build`]).
pub fn ts_model(
    model: &dualpose_model::vinet::pointnet::TsNet,
    config: &dualpose_model::vinet::pointnet::TsNetConfig,
    metadata: &Metadata,
) -> Result<ModelProto, OnnxError> {
    built("vinet_ts", metadata, |g| ts::build(g, model, config))
}

/// DualPoseNet (Iterative)'s refiner's model ([`iterative::build`]).
pub fn iterative_model(
    refiner: &dualpose_model::iterative::ResidualRefiner,
    metadata: &Metadata,
) -> Result<ModelProto, OnnxError> {
    built("dualposenet_iterative", metadata, |g| {
        iterative::build(g, refiner)
    })
}
