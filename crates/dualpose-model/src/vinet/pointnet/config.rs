//! The configuration of VI-Net's translation-and-size network.

use burn::prelude::*;

use crate::ModelError;

/// Every size of the translation-and-size network. The defaults are the official `model/PN2.py`
/// and `PointNet2MSG` of `model/module.py`: four multi-scale set-abstraction levels (512, 256,
/// 128 and 64 centres, two radii each, 16 and 32 neighbours), four feature-propagation modules
/// back to every input point, and the two per-point heads.
#[derive(Config, Debug, PartialEq)]
pub struct TsNetConfig {
    /// Categories (the size head has three outputs per category).
    #[config(default = 6)]
    pub classes: usize,
    /// Centres of each set-abstraction level.
    #[config(default = "vec![512, 256, 128, 64]")]
    pub centres: Vec<usize>,
    /// The two ball radii of each level, metres.
    #[config(default = "vec![[0.01, 0.02], [0.02, 0.04], [0.04, 0.08], [0.08, 0.16]]")]
    pub radii: Vec<[f32; 2]>,
    /// Neighbours gathered per ball, for the two radii of every level.
    #[config(default = "[16, 32]")]
    pub samples: [usize; 2],
    /// Widths of each level's shared MLP (the same for both radii; their outputs concatenate).
    #[config(
        default = "vec![vec![16, 16, 32], vec![32, 32, 64], vec![64, 64, 128], vec![128, 128, 256]]"
    )]
    pub abstraction: Vec<Vec<usize>>,
    /// Widths of the feature-propagation MLPs, from the input points' level up (the official
    /// `FP_modules` in order).
    #[config(default = "vec![vec![256, 256], vec![256, 256], vec![256, 256], vec![512, 512]]")]
    pub propagation: Vec<Vec<usize>>,
    /// Hidden widths of the translation and size heads.
    #[config(default = "[256, 128]")]
    pub head_hidden: [usize; 2],
    /// Dropout before each head's output layer (in training, by the masks of
    /// [`super::TsInput::with_dropout`]).
    #[config(default = 0.2)]
    pub dropout: f64,
}

impl TsNetConfig {
    /// Channels of the per-point input: the point and its colour.
    pub const INPUT_CHANNELS: usize = 6;

    /// The official network (the defaults).
    pub fn paper() -> Self {
        Self::new()
    }

    /// The same architecture for CPU training: a quarter of the centres of each level, half
    /// of the abstraction widths, a quarter of the per-point widths (the propagation to the
    /// input points and the heads, where the time goes).
    pub fn small() -> Self {
        Self::new()
            .with_centres(vec![128, 64, 32, 16])
            .with_abstraction(vec![
                vec![8, 8, 16],
                vec![16, 16, 32],
                vec![32, 32, 64],
                vec![64, 64, 128],
            ])
            .with_propagation(vec![
                vec![64, 64],
                vec![64, 64],
                vec![128, 128],
                vec![128, 128],
            ])
            .with_head_hidden([64, 32])
    }

    /// The preset `name` ("paper" or "small").
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "small" => Some(Self::small()),
            _ => None,
        }
    }

    /// Channels at each level: the input points', then each abstraction level's output.
    pub fn level_channels(&self) -> Vec<usize> {
        std::iter::once(Self::INPUT_CHANNELS)
            .chain(
                self.abstraction
                    .iter()
                    .map(|w| 2 * w.last().copied().unwrap_or(0)),
            )
            .collect()
    }

    /// The width of the per-point features the heads read.
    pub fn point_features(&self) -> usize {
        self.propagation
            .first()
            .and_then(|w| w.last())
            .copied()
            .unwrap_or(0)
    }

    fn invalid(field: &'static str, message: impl Into<String>) -> ModelError {
        ModelError::InvalidConfig {
            field,
            message: message.into(),
        }
    }

    /// Checks that the sizes fit together.
    pub fn validate(&self) -> Result<(), ModelError> {
        let levels = self.centres.len();
        if levels == 0 {
            return Err(Self::invalid("centres", "needs at least one level"));
        }
        for (field, len) in [
            ("radii", self.radii.len()),
            ("abstraction", self.abstraction.len()),
            ("propagation", self.propagation.len()),
        ] {
            if len != levels {
                return Err(Self::invalid(
                    field,
                    format!("has {len} levels, centres has {levels}"),
                ));
            }
        }
        if self.classes == 0 || self.centres.contains(&0) || self.samples.contains(&0) {
            return Err(Self::invalid(
                "centres",
                "classes, centres and samples must be positive",
            ));
        }
        if self.centres.windows(2).any(|w| w[1] > w[0]) {
            return Err(Self::invalid(
                "centres",
                "each level must have at most as many centres as the one below",
            ));
        }
        if self
            .radii
            .iter()
            .flatten()
            .any(|r| !(r.is_finite() && *r > 0.0))
        {
            return Err(Self::invalid("radii", "every radius must be positive"));
        }
        let widths = self.abstraction.iter().chain(&self.propagation);
        if widths.clone().any(|w| w.is_empty() || w.contains(&0)) || self.head_hidden.contains(&0) {
            return Err(Self::invalid(
                "abstraction",
                "every MLP needs at least one layer and positive widths",
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(Self::invalid("dropout", "must be in [0, 1)"));
        }
        Ok(())
    }
}
