//! The configuration of the whole network.

use burn::prelude::*;
use dualpose_sphere::TransformKind;
use serde::{Deserialize, Serialize};

use crate::ModelError;

/// Which encoder (the paper's Table 1 rows).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderVariant {
    /// DualPoseNet's Phi: two streams mixed by Spherical Fusion modules at the `fusion` indices.
    TwoStream,
    /// SCNN-EarlyFusion: one stream on the concatenated 4-channel signal, a convolution at every
    /// index, aggregation from the outputs at the `fusion` indices.
    EarlyFusion,
    /// SCNN-LateFusion: two independent streams with a convolution at every index; the
    /// aggregation reads the concatenation of both streams' outputs at the `fusion` indices.
    LateFusion,
}

/// How the multi-scale aggregation combines its FC outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FusionReduce {
    /// Element-wise maximum (the paper's choice).
    Max,
    /// Element-wise mean.
    Avg,
    /// Concatenation (`fc1` then sees `taps * agg_width` inputs).
    Cat,
}

/// How the network is told which object it looks at (`model.object_input`; instance level).
///
/// The paper's network has no object input: it infers the object from its look, so a recoloured
/// object can be taken for another. DenseFusion and PoseCNN give their networks the object index
/// that the segmentation provides; these are the two forms of that.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectInput {
    /// No object input (the paper, and every category-level network).
    #[default]
    None,
    /// Per-object output heads (DenseFusion's): every output layer (the explicit heads' and the
    /// implicit decoder's) has one block of outputs per object, and the object's block is read.
    Heads,
    /// A learned vector per object added to the pose feature f before both decoders.
    Embedding,
}

impl ObjectInput {
    /// The names, for messages.
    pub const NAMES: [&str; 3] = ["none", "heads", "embedding"];
}

/// Every size of DualPoseNet. The defaults are the paper / official configuration.
#[derive(Config, Debug, PartialEq)]
pub struct DualPoseNetConfig {
    /// Input grid size n0.
    #[config(default = 64)]
    pub grid: usize,
    /// Channels of the P (distance) input.
    #[config(default = 1)]
    pub p_channels: usize,
    /// Channels of the X (colour) input.
    #[config(default = 3)]
    pub x_channels: usize,
    /// Output channels per encoder index.
    #[config(default = "vec![16, 16, 32, 32, 64, 64, 128, 128]")]
    pub channels: Vec<usize>,
    /// Weighted average pooling after the stream blocks of that index.
    #[config(default = "vec![false, false, true, false, true, false, true, false]")]
    pub pool: Vec<bool>,
    /// Indices that are Spherical Fusion modules (aggregation taps for the ablation encoders).
    #[config(default = "vec![3, 5, 7]")]
    pub fusion: Vec<usize>,
    /// Filter anchors K (per layer min(K, n/2)).
    #[config(default = 8)]
    pub anchors: usize,
    /// Width of each aggregation FC.
    #[config(default = 1024)]
    pub agg_width: usize,
    /// `fc1`, `fc2`, ...; the last entry is the dimension of f.
    #[config(default = "vec![1024, 1024]")]
    pub enc_fc: Vec<usize>,
    /// Hidden widths of each explicit head.
    #[config(default = "vec![1024, 512]")]
    pub head_hidden: Vec<usize>,
    /// Hidden widths of the implicit decoder.
    #[config(default = "vec![1024, 512, 256]")]
    pub implicit_hidden: Vec<usize>,
    /// Points per instance N.
    #[config(default = 1024)]
    pub n_points: usize,
    /// Leaky-ReLU slope of the FC layers.
    #[config(default = 0.2)]
    pub leaky_slope: f64,
    /// Initial PReLU slope of the spherical blocks.
    #[config(default = 0.1)]
    pub prelu_init: f64,
    /// Encoder variant.
    #[config(default = "EncoderVariant::TwoStream")]
    pub encoder: EncoderVariant,
    /// Whether the implicit decoder exists (the "no Psi_im" ablation when false).
    #[config(default = true)]
    pub implicit: bool,
    /// Reduction of the aggregation.
    #[config(default = "FusionReduce::Max")]
    pub reduce: FusionReduce,
    /// Spherical transform implementation.
    #[config(default = "TransformKind::Auto")]
    pub transform: TransformKind,
    /// The object input ([`ObjectInput`]); none by default, so that networks saved before it
    /// existed load as they were trained.
    #[config(default = "ObjectInput::None")]
    pub object_input: ObjectInput,
    /// Objects the object input tells apart: object indices `0..objects` (the dataset's label
    /// values; training sets it from the dataset when left at 0).
    #[config(default = 0)]
    pub objects: usize,
}

/// Deserialises a saved [`DualPoseNetConfig`] through [`DualPoseNetConfig::from_saved`] (for
/// `#[serde(deserialize_with)]`).
pub fn deserialize_saved<'de, D>(deserializer: D) -> Result<DualPoseNetConfig, D::Error>
where
    D: serde::Deserializer<'de>,
{
    let value = serde_json::Value::deserialize(deserializer)?;
    DualPoseNetConfig::from_saved(value).map_err(serde::de::Error::custom)
}

/// One encoder index as planned from the configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LayerPlan {
    /// Encoder index.
    pub index: usize,
    /// Grid of the block's input and output.
    pub grid: usize,
    /// A fusion module (two-stream encoder) rather than stream blocks.
    pub fusion: bool,
    /// An aggregation tap.
    pub tap: bool,
    /// WAP after the stream blocks.
    pub pool: bool,
}

impl DualPoseNetConfig {
    /// The names of the presets, for messages.
    pub const PRESETS: [&str; 2] = ["paper", "small"];

    /// The preset `name` ([`DualPoseNetConfig::paper`] or [`DualPoseNetConfig::small`]); `None`
    /// for another name. The one preset parser of the project.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "small" => Some(Self::small()),
            _ => None,
        }
    }

    /// The paper configuration (the defaults).
    pub fn paper() -> Self {
        Self::new()
    }

    /// A small configuration for CPU training and tests (network-spec section 9.7): grid 32,
    /// channels [4, 4, 8, 8, 8, 8, 16, 16], 4 anchors, FC widths 64, N = 64.
    pub fn small() -> Self {
        Self::new()
            .with_grid(32)
            .with_channels(vec![4, 4, 8, 8, 8, 8, 16, 16])
            .with_anchors(4)
            .with_agg_width(64)
            .with_enc_fc(vec![64, 64])
            .with_head_hidden(vec![64, 32])
            .with_implicit_hidden(vec![64, 32, 16])
            .with_n_points(64)
    }

    fn invalid(field: &'static str, message: impl Into<String>) -> ModelError {
        ModelError::InvalidConfig {
            field,
            message: message.into(),
        }
    }

    /// The layer lists: channels, pooling and fusion indices, input channels.
    fn check_layers(&self) -> Result<(), ModelError> {
        if self.channels.is_empty() {
            return Err(Self::invalid("channels", "must not be empty"));
        }
        if self.pool.len() != self.channels.len() {
            return Err(Self::invalid(
                "pool",
                format!(
                    "has {} entries but channels has {}",
                    self.pool.len(),
                    self.channels.len()
                ),
            ));
        }
        if self.fusion.is_empty() {
            return Err(Self::invalid(
                "fusion",
                "needs at least one index (the aggregation reads them)",
            ));
        }
        for &i in &self.fusion {
            if i == 0 || i >= self.channels.len() {
                return Err(Self::invalid(
                    "fusion",
                    format!("index {i} is outside 1..{}", self.channels.len()),
                ));
            }
        }
        if self.channels.contains(&0) {
            return Err(Self::invalid("channels", "every entry must be positive"));
        }
        if self.p_channels == 0 || self.x_channels == 0 {
            return Err(Self::invalid(
                "p_channels",
                "input channels must be positive",
            ));
        }
        Ok(())
    }

    /// The widths of the fully connected parts, the points and the anchors.
    fn check_widths(&self) -> Result<(), ModelError> {
        for (field, widths) in [
            ("enc_fc", &self.enc_fc),
            ("head_hidden", &self.head_hidden),
            ("implicit_hidden", &self.implicit_hidden),
        ] {
            if widths.contains(&0) {
                return Err(Self::invalid(field, "every width must be positive"));
            }
        }
        if self.enc_fc.is_empty() {
            return Err(Self::invalid(
                "enc_fc",
                "needs at least one layer (its last width is the feature size)",
            ));
        }
        if self.implicit && self.implicit_hidden.is_empty() {
            return Err(Self::invalid("implicit_hidden", "needs at least one layer"));
        }
        if self.agg_width == 0 || self.n_points == 0 {
            return Err(Self::invalid(
                "agg_width",
                "agg_width and n_points must be positive",
            ));
        }
        if self.anchors < 2 {
            return Err(Self::invalid("anchors", "needs at least 2"));
        }
        Ok(())
    }

    /// Checks the rules of network-spec section 9.7 and returns the layer plan.
    pub fn plan(&self) -> Result<Vec<LayerPlan>, ModelError> {
        self.check_layers()?;
        self.check_widths()?;
        let two_stream = self.encoder == EncoderVariant::TwoStream;
        let mut grid = self.grid;
        let mut plan = Vec::with_capacity(self.channels.len());
        for index in 0..self.channels.len() {
            let tap = self.fusion.contains(&index);
            let fusion = two_stream && tap;
            if grid < 4 || !grid.is_multiple_of(2) {
                return Err(Self::invalid(
                    "grid",
                    format!(
                        "layer {index} would run on a {grid}x{grid} grid; every layer needs an even grid of at least 4"
                    ),
                ));
            }
            let pool = self.pool[index] && !fusion;
            plan.push(LayerPlan {
                index,
                grid,
                fusion,
                tap,
                pool,
            });
            if pool {
                grid /= 2;
            }
        }
        Ok(plan)
    }

    /// The fields added since the first saved configurations; their defaults (no object
    /// input) build the networks saved before them.
    const ADDED_FIELDS: [&str; 2] = ["object_input", "objects"];

    /// A configuration as any version saved it (a checkpoint's `state.json`): the fields of
    /// [`Self::ADDED_FIELDS`] it lacks take their defaults, which build the network it saved;
    /// any other missing field is an error.
    pub fn from_saved(mut value: serde_json::Value) -> Result<Self, serde_json::Error> {
        if let Some(fields) = value.as_object_mut() {
            let defaults = serde_json::to_value(Self::new())?;
            for key in Self::ADDED_FIELDS {
                if let (false, Some(default)) = (fields.contains_key(key), defaults.get(key)) {
                    fields.insert(key.into(), default.clone());
                }
            }
        }
        serde_json::from_value(value)
    }

    /// Checks that an object input has objects to tell apart (a configuration may leave the
    /// count at 0 for training to take from the dataset; a network cannot be built so).
    pub fn check_objects(&self) -> Result<(), ModelError> {
        if self.object_input != ObjectInput::None && self.objects == 0 {
            return Err(Self::invalid(
                "objects",
                "an object input needs the number of objects (at least 1)",
            ));
        }
        Ok(())
    }

    /// Output blocks of every output layer: [`Self::objects`] with per-object heads, else 1.
    pub fn head_blocks(&self) -> usize {
        match self.object_input {
            ObjectInput::Heads => self.objects.max(1),
            _ => 1,
        }
    }

    /// Dimension of the pose feature f.
    pub fn feature_dim(&self) -> usize {
        self.enc_fc.last().copied().unwrap_or(self.agg_width)
    }
}
