//! The image files of one NOCS-format frame: colour, depth (the style's encoding, with its
//! noise and holes), instance mask and coordinate map.

use std::path::Path;

use rand::Rng;

use dualpose_data::nocs::{CAMERA_DEPTH_SENTINEL, Style, encode_camera_depth, encode_coord};
use dualpose_data::png_io::{write_png_u8, write_png_u16};

use crate::SynthConfig;
use crate::SynthError;
use crate::render::{NO_OBJECT, Rendered, gaussian};

/// Writes the colour, depth (noised and holed from `rng`), mask and coordinate images of
/// `frame` at `prefix`.
pub(crate) fn write_frame_maps<R: Rng + ?Sized>(
    prefix: &Path,
    config: &SynthConfig,
    frame: &Rendered,
    rng: &mut R,
) -> Result<(), SynthError> {
    let with = |suffix: &str| dualpose_data::with_suffix(prefix, suffix);
    let (w, h) = (frame.width as u32, frame.height as u32);
    write_png_u8(&with("_color.png"), w, h, 3, &frame.color)?;
    let depth = depth_millimetres(config, frame, rng);
    match config.style {
        Style::Real => write_png_u16(&with("_depth.png"), w, h, &depth)?,
        Style::Camera => {
            let encoded: Vec<u8> = depth.iter().flat_map(|&d| encode_camera_depth(d)).collect();
            write_png_u8(&with("_depth.png"), w, h, 3, &encoded)?;
        }
    }
    let mask: Vec<u8> = frame
        .object
        .iter()
        .map(|&o| if o == NO_OBJECT { 255 } else { (o + 1) as u8 })
        .collect();
    write_png_u8(&with("_mask.png"), w, h, 1, &mask)?;
    let coord: Vec<u8> = frame
        .object
        .iter()
        .zip(&frame.nocs)
        .flat_map(|(&o, c)| {
            if o == NO_OBJECT {
                [0; 3]
            } else {
                encode_coord(*c)
            }
        })
        .collect();
    write_png_u8(&with("_coord.png"), w, h, 3, &coord)?;
    Ok(())
}

/// Depth in millimetres per pixel for the style: REAL sees the table, CAMERA only objects
/// (elsewhere the 32001 sentinel); optional noise and holes.
fn depth_millimetres<R: Rng + ?Sized>(
    config: &SynthConfig,
    frame: &Rendered,
    rng: &mut R,
) -> Vec<u16> {
    let (w, h) = (frame.width, frame.height);
    let mut mm: Vec<u16> = (0..w * h)
        .map(|i| {
            let z = frame.depth[i];
            let on_object = frame.object[i] != NO_OBJECT;
            if z <= 0.0 || (config.style == Style::Camera && !on_object) {
                return if config.style == Style::Camera {
                    CAMERA_DEPTH_SENTINEL
                } else {
                    0
                };
            }
            let noise = if config.depth_noise_mm > 0.0 {
                config.depth_noise_mm * z * z * gaussian(rng)
            } else {
                0.0
            };
            (z * 1000.0 + noise).round().clamp(1.0, 65535.0) as u16
        })
        .collect();
    if config.depth_holes > 0.0 {
        let hole = if config.style == Style::Camera {
            CAMERA_DEPTH_SENTINEL
        } else {
            0
        };
        let original = mm.clone();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let edge = (x + 1 < w && original[i].abs_diff(original[i + 1]) > 30)
                    || (y + 1 < h && original[i].abs_diff(original[i + w]) > 30);
                if rng.random::<f64>() < config.depth_holes || (edge && rng.random::<f64>() < 0.5) {
                    mm[i] = hole;
                }
            }
        }
    }
    mm
}
