//! A contact sheet of one frame: colour, depth, instance mask and coordinate map, read back
//! through the dataset readers.

use std::path::Path;

use dualpose_data::DataError;
use dualpose_data::nocs::{
    BACKGROUND_ID, FramePaths, read_color, read_coord, read_depth, read_mask,
};
use dualpose_data::png_io::write_png_u8;

/// Writes a 2 x 2 sheet (colour | depth, mask | coordinates) of the frame at `prefix` to `out`,
/// keeping every `step`-th pixel of each map (1 = full size).
pub fn contact_sheet(prefix: &Path, out: &Path, step: usize) -> Result<(), DataError> {
    let step = step.max(1);
    let paths = FramePaths::new(prefix);
    let color = read_color(&paths.color)?;
    let depth = read_depth(&paths.depth, true)?;
    let mask = read_mask(&paths.mask)?;
    let coord = read_coord(&paths.coord)?;
    let (w, h) = (color.width as usize, color.height as usize);
    for (path, size) in [
        (&paths.depth, (depth.width, depth.height)),
        (&paths.mask, (mask.width, mask.height)),
        (&paths.coord, (coord.width, coord.height)),
    ] {
        if size != (color.width, color.height) {
            return Err(DataError::format(
                path,
                "size differs from the colour image",
            ));
        }
    }
    let valid: Vec<u16> = depth
        .millimetres
        .iter()
        .copied()
        .filter(|d| *d > 0)
        .collect();
    let near = valid.iter().copied().min().unwrap_or(0) as f64;
    let far = valid.iter().copied().max().unwrap_or(1) as f64;
    let (pw, ph) = (w.div_ceil(step), h.div_ceil(step));
    let mut sheet = vec![0u8; 4 * pw * ph * 3];
    let mut put = |panel: usize, x: usize, y: usize, rgb: [u8; 3]| {
        let (px, py) = (x / step + (panel % 2) * pw, y / step + (panel / 2) * ph);
        let at = 3 * (py * 2 * pw + px);
        sheet[at..at + 3].copy_from_slice(&rgb);
    };
    for y in (0..h).step_by(step) {
        for x in (0..w).step_by(step) {
            let i = y * w + x;
            put(
                0,
                x,
                y,
                [
                    color.data[3 * i],
                    color.data[3 * i + 1],
                    color.data[3 * i + 2],
                ],
            );
            let d = depth.millimetres[i];
            let shade = if d == 0 {
                [0, 0, 0]
            } else {
                let t = 1.0 - (f64::from(d) - near) / (far - near).max(1.0);
                let v = (40.0 + 215.0 * t) as u8;
                [v, v, (0.6 * f64::from(v)) as u8 + 40]
            };
            put(1, x, y, shade);
            let id = mask.ids[i];
            let label = if id == BACKGROUND_ID {
                [20, 20, 20]
            } else {
                let k = u32::from(id);
                [
                    (60 + (k * 97) % 196) as u8,
                    (60 + (k * 57) % 196) as u8,
                    (60 + (k * 151) % 196) as u8,
                ]
            };
            put(2, x, y, label);
            let c = coord.data[i];
            let rgb = if id == BACKGROUND_ID {
                [0, 0, 0]
            } else {
                c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            };
            put(3, x, y, rgb);
        }
    }
    write_png_u8(out, 2 * pw as u32, 2 * ph as u32, 3, &sheet)
}
