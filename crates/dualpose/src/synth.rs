//! `dualpose synth`: generate a synthetic dataset in the NOCS, YCB-Video or LineMOD file
//! formats.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use dualpose_data::nocs::Style;
use dualpose_synth::{Generated, InstanceStyle, SynthConfig, SynthStyle, generate_style};

use dualpose_train::progress::Progress;

use crate::progress::Bars;

/// Options of `dualpose synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Output folder (created; must be empty or missing).
    #[arg(long)]
    out: PathBuf,
    /// Layout: `camera` (CAMERA25-like) or `real` (REAL275-like) category-level data, or `ycb`
    /// (YCB-Video) or `linemod` (DenseFusion's LineMOD) instance-level data.
    #[arg(long, default_value = "camera")]
    style: SynthStyle,
    /// Number of images over all splits.
    #[arg(long)]
    images: usize,
    /// Seed of every random choice; the same seed gives the same files.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Camera views per scene (YCB: frames per video; LineMOD frames are all distinct scenes).
    #[arg(long, default_value_t = 10)]
    views_per_scene: usize,
    /// Training shape instances per class.
    #[arg(long, default_value_t = 6)]
    train_models: usize,
    /// Unseen shape instances per class (test split only).
    #[arg(long, default_value_t = 2)]
    test_models: usize,
    /// Fraction of scenes in the test split (LineMOD: of each object's frames).
    #[arg(long, default_value_t = 0.2)]
    test_fraction: f64,
    /// Fraction of scenes in the holdout (validation) split.
    #[arg(long, default_value_t = 0.1)]
    holdout_fraction: f64,
    /// Depth noise at 1 m in millimetres (grows with depth squared).
    #[arg(long, default_value_t = 0.0)]
    depth_noise_mm: f64,
    /// Fraction of depth pixels dropped (and half of the depth-edge pixels).
    #[arg(long, default_value_t = 0.0)]
    depth_holes: f64,
    /// Perturb the segmentation results (jittered masks, missed and false detections).
    #[arg(long)]
    detection_noise: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Also write a contact sheet (colour, depth, mask, coordinates) of the first test image.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Keep every N-th pixel in the preview (1 = full size, 2 = half).
    #[arg(long, default_value_t = 1)]
    preview_step: usize,
}

/// Runs `dualpose synth`.
pub fn run(args: SynthArgs) -> Result<()> {
    if args.preview.is_some() && matches!(args.style, SynthStyle::Instance(_)) {
        anyhow::bail!(
            "--preview draws the maps of NOCS frames (colour, depth, mask, coordinates); the {} style has no coordinate maps, so leave --preview out",
            args.style
        );
    }
    let mut config = SynthConfig::new(args.style.nocs(), args.images, args.seed);
    config.views_per_scene = args.views_per_scene;
    config.train_models = args.train_models;
    config.test_models = args.test_models;
    config.test_fraction = args.test_fraction;
    config.holdout_fraction = args.holdout_fraction;
    config.depth_noise_mm = args.depth_noise_mm;
    config.depth_holes = args.depth_holes;
    config.detection_noise = args.detection_noise;
    if let Some(threads) = args.threads {
        config.threads = threads;
    }
    let bars = Bars::new();
    let task = bars.task("synth", "images");
    let progress = |done: usize, total: usize| task.update(done, total, "");
    let generated =
        generate_style(args.style, &config, &args.out, &progress).with_context(|| {
            format!(
                "generating a {} dataset in {}",
                args.style,
                args.out.display()
            )
        })?;
    drop(task);
    let summary = match generated {
        Generated::Nocs(summary) => summary,
        Generated::Instance(summary) => {
            print_instance_summary(&args, &summary, config.threads);
            return Ok(());
        }
    };
    let style = args.style.nocs();
    let images: usize = summary.images.iter().sum();
    println!(
        "wrote {images} images to {} (train {}, holdout {}, test {}) in {:.1} s: {:.2} images/s on {} threads",
        args.out.display(),
        summary.images[0],
        summary.images[1],
        summary.images[2],
        summary.seconds,
        images as f64 / summary.seconds.max(1e-9),
        config.threads
    );
    let names = dualpose_data::nocs::CLASS_NAMES;
    let counts: Vec<String> = (0..7)
        .map(|c| {
            format!(
                "{} {}",
                if c == 0 { "distractor" } else { names[c] },
                summary.instances[c]
            )
        })
        .collect();
    println!("visible instances: {}", counts.join(", "));
    if let Some(sheet) = args.preview {
        let (root, test) = match style {
            Style::Camera => ("CAMERA", "val/00000"),
            Style::Real => ("Real", "test/scene_1"),
        };
        let mut prefix = args.out.join(root).join(test).join("0000");
        if summary.images[2] == 0 {
            prefix = args.out.join(root).join(match style {
                Style::Camera => "train/00000/0000",
                Style::Real => "train/scene_1/0000",
            });
        }
        dualpose_synth::preview::contact_sheet(&prefix, &sheet, args.preview_step)
            .with_context(|| format!("writing the preview {}", sheet.display()))?;
        println!(
            "preview of {} written to {}",
            prefix.display(),
            sheet.display()
        );
    }
    Ok(())
}

/// Prints what an instance-level generation wrote.
fn print_instance_summary(
    args: &SynthArgs,
    summary: &dualpose_synth::InstanceSummary,
    threads: usize,
) {
    let images: usize = summary.frames.iter().sum();
    let (train, val, test) = match summary.style {
        InstanceStyle::Ycb => (
            "image_sets/train.txt",
            "image_sets/val.txt",
            "image_sets/keyframe.txt",
        ),
        InstanceStyle::Linemod => ("data/*/train.txt", "-", "data/*/test.txt"),
    };
    println!(
        "wrote {images} frames to {} (train {} in {train}, validation {} in {val}, test {} in {test}) in {:.1} s: {:.2} frames/s on {threads} threads",
        args.out.display(),
        summary.frames[0],
        summary.frames[1],
        summary.frames[2],
        summary.seconds,
        images as f64 / summary.seconds.max(1e-9),
    );
    let objects: Vec<String> = summary
        .objects
        .iter()
        .map(|o| {
            format!(
                "{} {}{}",
                o.label,
                o.name,
                if o.symmetric { " (symmetric)" } else { "" }
            )
        })
        .collect();
    println!(
        "{} annotated objects; instances: {}",
        summary.annotations,
        objects.join(", ")
    );
}
