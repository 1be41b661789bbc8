//! Raster drawing: pixels, lines, text and the chart layout.

use std::path::Path;

use font8x8::legacy::BASIC_LEGACY;

use crate::{Chart, PALETTE, PlotError};

/// An RGB image.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB bytes.
    pub pixels: Vec<u8>,
}

const AXIS: [u8; 3] = [40, 40, 40];
const GRID: [u8; 3] = [225, 225, 225];
const GLYPH: i64 = 8;

impl Image {
    /// A white image.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            pixels: vec![255; width as usize * height as usize * 3],
        }
    }

    /// An image from row-major RGB bytes; `None` when the length does not match.
    pub fn from_rgb(width: u32, height: u32, pixels: Vec<u8>) -> Option<Self> {
        (pixels.len() == width as usize * height as usize * 3).then_some(Self {
            width,
            height,
            pixels,
        })
    }

    /// The colour at (x, y).
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }

    fn set(&mut self, x: i64, y: i64, colour: [u8; 3]) {
        if x >= 0 && y >= 0 && x < i64::from(self.width) && y < i64::from(self.height) {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&colour);
        }
    }

    /// Draws a line of `width` pixels from `(x0, y0)` to `(x1, y1)`, clipped to the image.
    pub fn line(
        &mut self,
        (x0, y0): (i64, i64),
        (x1, y1): (i64, i64),
        colour: [u8; 3],
        width: u32,
    ) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        let half = i64::from(width) / 2;
        loop {
            for ox in -half..(i64::from(width) - half) {
                for oy in -half..(i64::from(width) - half) {
                    self.set(x + ox, y + oy, colour);
                }
            }
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Writes `text` in the built-in 8x8 font with its top-left corner at `(x, y)`.
    pub fn text(&mut self, text: &str, x: i64, y: i64, colour: [u8; 3]) {
        for (k, c) in text.chars().enumerate() {
            let glyph = BASIC_LEGACY
                .get(c as usize)
                .copied()
                .unwrap_or(BASIC_LEGACY[b'?' as usize]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        self.set(x + k as i64 * GLYPH + col, y + row as i64, colour);
                    }
                }
            }
        }
    }

    fn text_vertical(&mut self, text: &str, x: i64, y: i64, colour: [u8; 3]) {
        // Rotated 90 degrees counter-clockwise, reading bottom to top from (x, y).
        for (k, c) in text.chars().enumerate() {
            let glyph = BASIC_LEGACY
                .get(c as usize)
                .copied()
                .unwrap_or(BASIC_LEGACY[b'?' as usize]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        self.set(x + row as i64, y - k as i64 * GLYPH - col, colour);
                    }
                }
            }
        }
    }

    /// PNG bytes of the image.
    pub fn encode_png(&self) -> Result<Vec<u8>, String> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
            writer
                .write_image_data(&self.pixels)
                .map_err(|e| e.to_string())?;
        }
        Ok(out)
    }

    /// Writes the image as a PNG atomically.
    pub fn save_png(&self, path: &Path) -> Result<(), PlotError> {
        let name = path.display().to_string();
        let bytes = self.encode_png().map_err(|message| PlotError::Encode {
            path: name.clone(),
            message,
        })?;
        dualpose_io::write_atomically(path, &bytes)
            .map_err(|source| PlotError::Io { path: name, source })
    }
}

/// About five "nice" tick values (1, 2 or 5 times a power of ten) covering [low, high].
fn ticks(low: f64, high: f64) -> Vec<f64> {
    let span = high - low;
    if span <= 0.0 || !span.is_finite() {
        return vec![low];
    }
    let raw = span / 5.0;
    let power = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * power)
        .find(|s| span / s <= 6.0)
        .unwrap_or(10.0 * power);
    let first = (low / step).ceil() * step;
    (0..)
        .map(|k| first + f64::from(k) * step)
        .take_while(|v| *v <= high + step * 1e-9)
        .take(20)
        .collect()
}

fn format_tick(v: f64, step: f64) -> String {
    if v.abs() >= 1e5 || (v != 0.0 && v.abs() < 1e-3) {
        return format!("{v:.0e}");
    }
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{v:.decimals$}")
}

/// The label of a tick at `10^t` on a logarithmic axis: `1e-3` at whole decades, otherwise two
/// significant digits (`3.2e-4`), so that ticks between decades do not repeat a decade's label.
fn log_tick_label(t: f64) -> String {
    if (t - t.round()).abs() < 1e-9 {
        format!("1e{:.0}", t.round())
    } else {
        format!("{:.1e}", 10f64.powf(t))
    }
}

pub(crate) fn draw_chart(
    image: &mut Image,
    chart: &Chart,
    x0: i64,
    y0: i64,
    width: i64,
    height: i64,
) {
    let points: Vec<Vec<(f64, f64)>> = chart
        .series
        .iter()
        .map(|s| {
            s.points
                .iter()
                .map(|&(x, y)| (x, chart.scale_y(y)))
                .collect()
        })
        .collect();
    let legend_width = 8
        + GLYPH
            * chart
                .series
                .iter()
                .map(|s| s.label.chars().count() as i64)
                .max()
                .unwrap_or(0)
                .min(16)
        + 28;
    let area = PlotArea {
        left: x0 + 64,
        right: x0 + width - 12 - legend_width,
        top: y0 + 28,
        bottom: y0 + height - 44,
        ranges: axis_ranges(chart, &points),
    };
    draw_axes(image, chart, &area, x0, y0);
    draw_series(image, chart, &points, &area);
}

impl Chart {
    /// A value as the y axis plots it: its log10 on a log axis (NaN for values ≤ 0).
    fn scale_y(&self, y: f64) -> f64 {
        if self.log_y {
            if y > 0.0 { y.log10() } else { f64::NAN }
        } else {
            y
        }
    }
}

/// The plotted `(x_low, x_high, y_low, y_high)`: the finite points' extent (or the chart's y
/// range), never empty.
fn axis_ranges(chart: &Chart, points: &[Vec<(f64, f64)>]) -> (f64, f64, f64, f64) {
    let finite = || {
        points
            .iter()
            .flatten()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let (mut x_low, mut x_high) = finite()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(x, _)| {
            (a.min(x), b.max(x))
        });
    let (mut y_low, mut y_high) = match chart.y_range {
        Some((a, b)) => (chart.scale_y(a), chart.scale_y(b)),
        None => finite().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &(_, y)| {
            (a.min(y), b.max(y))
        }),
    };
    if !x_low.is_finite() {
        (x_low, x_high) = (0.0, 1.0);
    }
    if !y_low.is_finite() || !y_high.is_finite() {
        (y_low, y_high) = (0.0, 1.0);
    }
    if x_high <= x_low {
        x_high = x_low + 1.0;
    }
    if y_high <= y_low {
        let pad = if y_low == 0.0 { 1.0 } else { y_low.abs() * 0.1 };
        (y_low, y_high) = (y_low - pad, y_high + pad);
    }
    (x_low, x_high, y_low, y_high)
}

/// The plot's pixel box and the value ranges it shows.
struct PlotArea {
    left: i64,
    right: i64,
    top: i64,
    bottom: i64,
    /// `(x_low, x_high, y_low, y_high)`.
    ranges: (f64, f64, f64, f64),
}

impl PlotArea {
    /// The pixel of a plotted value.
    fn to_px(&self, x: f64, y: f64) -> (i64, i64) {
        let (x_low, x_high, y_low, y_high) = self.ranges;
        let (left, right, top, bottom) = (self.left, self.right, self.top, self.bottom);
        let px = left as f64 + (x - x_low) / (x_high - x_low) * (right - left) as f64;
        let py = bottom as f64 - (y - y_low) / (y_high - y_low) * (bottom - top) as f64;
        (px.round() as i64, py.round() as i64)
    }
}

/// The grid, ticks, tick labels, axes, title and axis labels.
fn draw_axes(image: &mut Image, chart: &Chart, area: &PlotArea, x0: i64, y0: i64) {
    let (x_low, x_high, y_low, y_high) = area.ranges;
    let (left, right, top, bottom) = (area.left, area.right, area.top, area.bottom);
    let x_ticks = ticks(x_low, x_high);
    let x_step = x_ticks.get(1).map_or(1.0, |b| b - x_ticks[0]);
    for &t in &x_ticks {
        let (px, _) = area.to_px(t, y_low);
        image.line((px, top), (px, bottom), GRID, 1);
        let label = format_tick(t, x_step);
        image.text(
            &label,
            px - GLYPH * label.len() as i64 / 2,
            bottom + 6,
            AXIS,
        );
    }
    let y_ticks = ticks(y_low, y_high);
    let y_step = y_ticks.get(1).map_or(1.0, |b| b - y_ticks[0]);
    for &t in &y_ticks {
        let (_, py) = area.to_px(x_low, t);
        image.line((left, py), (right, py), GRID, 1);
        let label = if chart.log_y {
            log_tick_label(t)
        } else {
            format_tick(t, y_step)
        };
        image.text(&label, left - 6 - GLYPH * label.len() as i64, py - 4, AXIS);
    }
    image.line((left, bottom), (right, bottom), AXIS, 1);
    image.line((left, top), (left, bottom), AXIS, 1);
    let title_x = (left + right) / 2 - GLYPH * chart.title.len() as i64 / 2;
    image.text(&chart.title, title_x, y0 + 10, AXIS);
    image.text(
        &chart.x_label,
        (left + right) / 2 - GLYPH * chart.x_label.len() as i64 / 2,
        bottom + 22,
        AXIS,
    );
    image.text_vertical(
        &chart.y_label,
        x0 + 6,
        (top + bottom) / 2 + GLYPH * chart.y_label.len() as i64 / 2,
        AXIS,
    );
}

/// The series, clipped to the plot area, and their legend.
fn draw_series(image: &mut Image, chart: &Chart, points: &[Vec<(f64, f64)>], area: &PlotArea) {
    let (left, right, top, bottom) = (area.left, area.right, area.top, area.bottom);
    for (k, (series, pts)) in chart.series.iter().zip(points).enumerate() {
        let colour = series.colour.unwrap_or(PALETTE[k % PALETTE.len()]);
        let mut previous: Option<(i64, i64)> = None;
        for &(x, y) in pts {
            if !(x.is_finite() && y.is_finite()) {
                previous = None;
                continue;
            }
            let (px, py) = area.to_px(x, y);
            let p = (px.clamp(left, right), py.clamp(top, bottom));
            if let Some(q) = previous {
                image.line(q, p, colour, series.width);
            } else {
                image.line(p, p, colour, series.width);
            }
            previous = Some(p);
        }
        let ly = top + 4 + k as i64 * 14;
        image.line((right + 10, ly + 4), (right + 28, ly + 4), colour, 3);
        let label: String = series.label.chars().take(16).collect();
        image.text(&label, right + 34, ly, AXIS);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_ticks_between_decades_keep_their_value() {
        assert_eq!(log_tick_label(-3.0), "1e-3");
        assert_eq!(log_tick_label(-3.5), "3.2e-4");
        assert_ne!(log_tick_label(-4.0), log_tick_label(-3.5));
    }

    #[test]
    fn ticks_are_nice_and_cover_the_range() {
        assert_eq!(
            ticks(0.0, 1.0),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        assert_eq!(
            ticks(0.0, 60.0),
            vec![0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
        );
        assert_eq!(format_tick(0.25, 0.05), "0.25");
        assert_eq!(format_tick(20.0, 10.0), "20");
    }
}
