//! The configuration of VI-Net.

use burn::prelude::*;

use crate::ModelError;

/// Every size of VI-Net. The defaults are the official configuration (`config/base.yaml`,
/// `model/VI_Net.py`: resolution 64, `ds_rate` 2).
#[derive(Config, Debug, PartialEq)]
pub struct VINetConfig {
    /// Input grid n (the maps are `n x n`; the feature sphere and the bins are `n / 2`).
    #[config(default = 64)]
    pub grid: usize,
    /// Channels of the distance map.
    #[config(default = 1)]
    pub dis_channels: usize,
    /// Channels of the colour map.
    #[config(default = 3)]
    pub rgb_channels: usize,
    /// Widths of the encoders' four residual layers (the stem has the first); the last is also
    /// the width of the pyramid and of the feature sphere.
    #[config(default = "vec![64, 128, 256, 256]")]
    pub widths: Vec<usize>,
    /// Basic blocks per residual layer (ResNet-18).
    #[config(default = "vec![2, 2, 2, 2]")]
    pub blocks: Vec<usize>,
    /// Widths of the V-branch's pointwise embedding.
    #[config(default = "vec![256, 1024]")]
    pub viewpoint_embed: Vec<usize>,
    /// Hidden widths of each bin classifier.
    #[config(default = "vec![512, 256]")]
    pub classifier_hidden: Vec<usize>,
    /// Widths of the I-branch's five convolutions.
    #[config(default = "vec![256, 256, 256, 512, 1024]")]
    pub inplane_convs: Vec<usize>,
    /// Hidden widths of the I-branch's MLP.
    #[config(default = "vec![512, 256]")]
    pub inplane_hidden: Vec<usize>,
}

impl VINetConfig {
    /// The names of the presets, for messages.
    pub const PRESETS: [&str; 2] = ["paper", "small"];

    /// The preset `name`; `None` for another name.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "small" => Some(Self::small()),
            _ => None,
        }
    }

    /// The official configuration (the defaults).
    pub fn paper() -> Self {
        Self::new()
    }

    /// The same architecture sized for CPU training: a 32 x 32 grid (16 bins), a quarter of
    /// the widths, an eighth of the widest layers.
    pub fn small() -> Self {
        Self::new()
            .with_grid(32)
            .with_widths(vec![16, 32, 64, 64])
            .with_viewpoint_embed(vec![64, 128])
            .with_classifier_hidden(vec![64, 32])
            .with_inplane_convs(vec![64, 64, 64, 128, 128])
            .with_inplane_hidden(vec![64, 32])
    }

    /// The side of the feature sphere and the number of bins of each classifier.
    pub fn bins(&self) -> usize {
        self.grid / 2
    }

    fn invalid(field: &'static str, message: impl Into<String>) -> ModelError {
        ModelError::InvalidConfig {
            field,
            message: message.into(),
        }
    }

    /// Checks that the sizes fit together.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.grid < 16 || !self.grid.is_multiple_of(16) {
            return Err(Self::invalid(
                "grid",
                format!(
                    "{} is not a multiple of 16 (the encoders halve it three times, the \
                     I-branch the feature sphere three times)",
                    self.grid
                ),
            ));
        }
        if self.dis_channels == 0 || self.rgb_channels == 0 {
            return Err(Self::invalid(
                "dis_channels",
                "input channels must be positive",
            ));
        }
        let lists: [(&'static str, &[usize], Option<usize>); 6] = [
            ("widths", &self.widths, Some(4)),
            ("blocks", &self.blocks, Some(4)),
            ("viewpoint_embed", &self.viewpoint_embed, None),
            ("classifier_hidden", &self.classifier_hidden, None),
            ("inplane_convs", &self.inplane_convs, Some(5)),
            ("inplane_hidden", &self.inplane_hidden, None),
        ];
        for (field, values, length) in lists {
            if let Some(n) = length
                && values.len() != n
            {
                return Err(Self::invalid(
                    field,
                    format!("has {} entries, expected {n}", values.len()),
                ));
            }
            if values.contains(&0) {
                return Err(Self::invalid(field, "every entry must be positive"));
            }
        }
        Ok(())
    }
}
