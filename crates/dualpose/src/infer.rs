//! `dualpose infer`: poses, sizes and 3D boxes for the masked objects of one RGB-D frame, as
//! JSON on stdout, and an overlay PNG.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use dualpose_geometry::camera::Intrinsics;
use dualpose_train::infer::{
    FrameInput, FramePredictor, SettingsSource, classes_of_meta, infer_frame, read_frame,
};

use crate::backend::BackendArg;
use crate::config::{CheckpointArg, OptionalConfigArgs};
use dualpose_train::progress::Bars;

/// Options of `dualpose infer`.
#[derive(Debug, Args)]
pub struct InferArgs {
    #[command(flatten)]
    checkpoint: CheckpointArg,
    /// Colour image (8-bit RGB or RGBA PNG).
    #[arg(long)]
    color: PathBuf,
    /// Depth image: 16-bit values in units of `--depth-scale` millimetres, or the CAMERA
    /// 3-channel encoding.
    #[arg(long)]
    depth: PathBuf,
    /// Millimetres per depth unit (BOP's `depth_scale`): 1 for NOCS, LineMOD and the generated
    /// data, 0.1 for a YCB-Video depth PNG (0.1 mm units, `factor_depth` 10,000).
    #[arg(long, default_value_t = 1.0, value_parser = parse_depth_scale)]
    depth_scale: f64,
    /// Instance mask: ids per pixel (0 and 255 background), or a binary 0 / 255 mask (one object).
    #[arg(long)]
    mask: PathBuf,
    /// NOCS `*_meta.txt` giving each instance id its class (`instance_id class_id name` lines;
    /// optional for DualPoseNet without an object input; VI-Net needs it, its size head being per
    /// class, and so does a network with `model.object_input`, the class id being the YCB-Video
    /// class index or the LineMOD object id).
    #[arg(long)]
    meta: Option<PathBuf>,
    /// Camera intrinsics `fx,fy,cx,cy` (pixels).
    #[arg(long)]
    intrinsics: Intrinsics,
    /// Refine each instance, with the `[refine]` settings of the configuration (`--config`,
    /// else the run folder's `config.toml`, else their defaults) and the training loss of the
    /// checkpoint.
    #[arg(long)]
    refine: bool,
    /// Apply the run's second stage (DualPoseNet (Iterative), `iterative.test_iterations` times,
    /// else as many as it was trained with) to the pose, after refinement with `--refine`.
    #[arg(long)]
    iterative: bool,
    #[command(flatten)]
    config: OptionalConfigArgs,
    /// Overlay PNG to write.
    #[arg(long, default_value = "overlay.png")]
    overlay: PathBuf,
    #[command(flatten)]
    backend: BackendArg,
}

fn parse_depth_scale(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "`{text}` is not a positive number of millimetres per depth unit (0.1 for YCB-Video)"
        )),
    }
}

/// Runs `dualpose infer`.
pub fn run(args: InferArgs) -> Result<()> {
    let (color, depth, mask) = read_frame(&args.color, &args.depth, args.depth_scale, &args.mask)?;
    let config = args.config.load()?;
    let device = args.backend.device()?;
    let mut predictor =
        FramePredictor::open(&args.checkpoint.checkpoint, config.as_ref(), &device)?;
    if let SettingsSource::RunFolder(path) = &predictor.settings.source {
        eprintln!("settings: {}", path.display());
    }
    // As `dualpose eval --iterative`: the `[iterative]` test settings of the configuration the
    // other settings came from.
    predictor.prepare(
        args.refine
            .then_some("--refine (the refined learning of pose consistency)"),
        args.iterative.then_some("--iterative (the second stage)"),
    )?;
    let frame = FrameInput {
        color: &color,
        depth: &depth,
        mask: &mask,
        depth_path: &args.depth,
        mask_path: &args.mask,
        classes: match &args.meta {
            Some(path) => classes_of_meta(path)?,
            None => Vec::new(),
        },
        class_names: &predictor.class_names,
        intrinsics: args.intrinsics,
    };
    let bars = Bars::notes_on_stderr();
    let inference = infer_frame(&frame, predictor.model.estimator(), &bars)?;
    inference
        .overlay
        .save_png(&args.overlay)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", args.overlay.display()))?;
    println!("{}", serde_json::to_string_pretty(&inference.objects)?);
    eprintln!("overlay: {}", args.overlay.display());
    Ok(())
}
