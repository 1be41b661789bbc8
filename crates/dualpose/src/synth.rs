//! `dualpose synth`: generate a synthetic dataset in the NOCS, YCB-Video or LineMOD file
//! formats.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use dualpose_synth::{Generated, SynthSettings, SynthStyle, generate_style};

use dualpose_train::progress::Progress;

use dualpose_train::progress::Bars;

/// Options of `dualpose synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// What to generate and where (the settings of `[data.synthesize]`).
    #[command(flatten)]
    settings: SynthSettings,
    /// Also write a contact sheet (colour, depth, mask, coordinates) of the first test image.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Keep every N-th pixel in the preview (1 = full size, 2 = half).
    #[arg(long, default_value_t = 1)]
    preview_step: usize,
}

/// Runs `dualpose synth`.
pub fn run(args: SynthArgs) -> Result<()> {
    let s = &args.settings;
    if args.preview.is_some() && matches!(s.style, SynthStyle::Instance(_)) {
        anyhow::bail!(
            "--preview draws the maps of NOCS frames (colour, depth, mask, coordinates); the {} style has no coordinate maps, so leave --preview out",
            s.style
        );
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let config = dualpose_synth::SynthConfig::from_settings(s, cores);
    let bars = Bars::new();
    let task = bars.task("synth", "images");
    let progress = |done: usize, total: usize| task.update(done, total, "");
    let generated = generate_style(s.style, &config, &s.root, &progress)
        .with_context(|| format!("generating a {} dataset in {}", s.style, s.root.display()))?;
    drop(task);
    let summary = match generated {
        Generated::Nocs(summary) => summary,
        Generated::Instance(summary) => {
            print_instance_summary(&args, &summary, config.threads);
            return Ok(());
        }
    };
    let style = s.style.nocs();
    let images: usize = summary.images.iter().sum();
    println!(
        "wrote {images} images to {} (train {}, holdout {}, test {}) in {:.1} s: {:.2} images/s on {} threads",
        s.root.display(),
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
        let prefix = summary.first_frame(&s.root, style);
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
    let [train, val, test] = dualpose_synth::instance_level::split_lists(summary.style);
    println!(
        "wrote {images} frames to {} (train {} in {train}, validation {} in {val}, test {} in {test}) in {:.1} s: {:.2} frames/s on {threads} threads",
        args.settings.root.display(),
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
