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
    println!("{}", generated.describe(&s.root, config.threads));
    let Generated::Nocs(summary) = generated else {
        return Ok(());
    };
    let style = s.style.nocs();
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
