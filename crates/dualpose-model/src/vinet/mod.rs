//! VI-Net (Lin et al., ICCV 2023): the rotation of an object from the spherical maps of its
//! normalised points, as a viewpoint (the direction of the object's up axis, classified over
//! the bins of the feature sphere) and an in-plane rotation regressed in the viewpoint's frame.
//!
//! - [`config`]: [`VINetConfig`] (the official configuration, [`VINetConfig::small`]).
//! - [`layers`]: the spherical padding, SPA-SConv, SPA-SMaxPool, PyTorch-style batch norm.
//! - [`resnet`], [`fpn`]: the two ResNet-18-style encoders and the spherical feature pyramid.
//! - [`viewpoint`]: the V-branch, its bins and rotations.
//! - [`inplane`]: the I-branch (3-nearest-neighbour resampling, convolutions, 6D rotation).
//! - [`target`]: the training targets (symmetric canonicalisation, the official axis order,
//!   the bins) and the input maps, without Burn.
//! - [`loss`]: the sigmoid focal loss of the bins and the L1 loss of the rotation.
//! - [`pointnet`]: the translation-and-size network (PointNet++ MSG, official `model/PN2.py`).
//!
//! Maps are `[B, C, n, n]`: rows are colatitude (from +z), columns azimuth (from +x), as the
//! official `Feat2Smap` returns them.

pub mod config;
pub mod fpn;
pub mod inplane;
pub mod layers;
pub mod loss;
pub mod pointnet;
pub mod resnet;
pub mod target;
pub mod viewpoint;

use burn::prelude::*;

pub use config::VINetConfig;
pub use viewpoint::ViewpointBins;

use crate::ModelError;
use fpn::SphericalFpn;
use inplane::InPlaneBranch;
use viewpoint::{ViewpointBranch, viewpoint_rotations};

/// A batch of VI-Net inputs.
#[derive(Debug, Clone)]
pub struct VINetInput {
    /// Distance maps `[B, Cd, n, n]`.
    pub dis: Tensor<4>,
    /// Colour maps `[B, Cr, n, n]`.
    pub rgb: Tensor<4>,
}

/// What VI-Net computes for a batch.
#[derive(Debug, Clone)]
pub struct VINetOutput {
    /// The rotation `viewpoint · in_plane`, `[B, 3, 3]`, in the network's axis order (its
    /// columns are the object's z, x and y axes: [`target::from_network_axes`]).
    pub rotation: Tensor<3>,
    /// Azimuth logits `[B, m]`.
    pub azimuth_logits: Tensor<2>,
    /// Colatitude logits `[B, m]`.
    pub colatitude_logits: Tensor<2>,
    /// The viewpoint rotation of the bins used, `[B, 3, 3]` (constant).
    pub viewpoint: Tensor<3>,
    /// The in-plane rotation, `[B, 3, 3]`.
    pub in_plane: Tensor<3>,
    /// The bins the I-branch resampled by.
    pub bins: Vec<ViewpointBins>,
}

/// VI-Net's rotation network.
#[derive(Module, Debug)]
pub struct VINet {
    /// The spherical FPN.
    pub backbone: SphericalFpn,
    /// The V-branch.
    pub viewpoint: ViewpointBranch,
    /// The I-branch.
    pub in_plane: InPlaneBranch,
}

impl VINetConfig {
    /// Builds the network with the official initialisation (seed the device for
    /// reproducibility).
    pub fn init(&self, device: &Device) -> Result<VINet, ModelError> {
        self.validate()?;
        let width = self.widths[3];
        Ok(VINet {
            backbone: SphericalFpn::new(
                self.dis_channels,
                self.rgb_channels,
                &self.widths,
                &self.blocks,
                device,
            ),
            viewpoint: ViewpointBranch::new(
                width,
                &self.viewpoint_embed,
                &self.classifier_hidden,
                device,
            ),
            in_plane: InPlaneBranch::new(
                width,
                self.bins(),
                &self.inplane_convs,
                &self.inplane_hidden,
                device,
            ),
        })
    }

    /// Builds the network with weights drawn from `seed` on the host, as
    /// [`crate::DualPoseNetConfig::init_seeded`] does: one seed, one network on every backend.
    pub fn init_seeded(&self, seed: u64, device: &Device) -> Result<VINet, ModelError> {
        crate::model::init_on_host(seed, device, |host| self.init(host))
    }

    /// Checks that the input shapes fit the network.
    pub fn check_input(&self, input: &VINetInput) -> Result<(), ModelError> {
        let [b, cd, h, w] = input.dis.dims();
        let [b2, cr, h2, w2] = input.rgb.dims();
        let n = self.grid;
        if [h, w, h2, w2] != [n; 4] {
            return Err(ModelError::Shape(format!(
                "maps are {h}x{w} and {h2}x{w2}, the network expects {n}x{n}"
            )));
        }
        if cd != self.dis_channels || cr != self.rgb_channels {
            return Err(ModelError::Shape(format!(
                "map channels are {cd} and {cr}, expected {} and {}",
                self.dis_channels, self.rgb_channels
            )));
        }
        if b != b2 {
            return Err(ModelError::Shape(format!("batch sizes differ: {b}, {b2}")));
        }
        Ok(())
    }
}

impl VINet {
    /// Runs the network. `bins` chooses the viewpoint the I-branch works in, one per instance:
    /// in training the (jittered) ground-truth bins ([`target::jitter_bins`]), at test time
    /// `None`, the bins of the largest logits.
    pub fn forward(&self, input: VINetInput, bins: Option<&[ViewpointBins]>) -> VINetOutput {
        let features = self.backbone.forward(input.dis, input.rgb);
        let (azimuth_logits, colatitude_logits) = self.viewpoint.forward(features.clone());
        let m = features.dims()[2];
        let bins = match bins {
            Some(bins) => bins.to_vec(),
            None => ViewpointBins::predicted(azimuth_logits.clone(), colatitude_logits.clone()),
        };
        let device = features.device();
        let viewpoint = viewpoint_rotations(&bins, m, &device);
        let in_plane = self.in_plane.forward(features, &bins);
        VINetOutput {
            rotation: viewpoint.clone().matmul(in_plane.clone()),
            azimuth_logits,
            colatitude_logits,
            viewpoint,
            in_plane,
            bins,
        }
    }
}
