//! Small line charts rendered to PNG with a built-in 8x8 bitmap font, with no system
//! dependencies: loss curves of the trainer and the metric curves of `dualpose metrics`.
//!
//! ```
//! use dualpose_plot::{Chart, Figure, Series};
//! let chart = Chart::new("loss", "step", "value")
//!     .with_series(Series::new("train", vec![(0.0, 1.0), (1.0, 0.5), (2.0, 0.3)]));
//! let image = Figure::new(vec![chart], 1).render();
//! assert_eq!((image.width, image.height), (Figure::PANEL_WIDTH, Figure::PANEL_HEIGHT));
//! ```

mod canvas;

use std::path::Path;

pub use canvas::Image;

/// Errors from writing a figure.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// PNG encoding failed.
    #[error("encoding {path}: {message}")]
    Encode {
        /// Target file.
        path: String,
        /// Encoder message.
        message: String,
    },
    /// Writing the file failed.
    #[error("writing {path}: {source}")]
    Io {
        /// Target file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Colours given to series in order.
pub const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [0, 0, 0],
];

/// One polyline; NaN or infinite points break the line.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// (x, y) points in drawing order.
    pub points: Vec<(f64, f64)>,
    /// Colour, or the palette entry of its position when `None`.
    pub colour: Option<[u8; 3]>,
    /// Line width in pixels.
    pub width: u32,
}

impl Series {
    /// A series with the automatic colour and a 2-pixel line.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            points,
            colour: None,
            width: 2,
        }
    }

    /// The same series with a fixed colour and width.
    pub fn styled(mut self, colour: [u8; 3], width: u32) -> Self {
        self.colour = Some(colour);
        self.width = width;
        self
    }
}

/// One panel: axes, title, labels and series.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    /// Title above the panel.
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Fixed y range; the data range when `None`.
    pub y_range: Option<(f64, f64)>,
    /// Logarithmic y axis (base 10; non-positive values are dropped).
    pub log_y: bool,
}

impl Chart {
    /// An empty chart.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            y_range: None,
            log_y: false,
        }
    }

    /// Adds a series.
    pub fn with_series(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    /// Fixes the y range.
    pub fn with_y_range(mut self, low: f64, high: f64) -> Self {
        self.y_range = Some((low, high));
        self
    }

    /// Uses a logarithmic y axis.
    pub fn with_log_y(mut self) -> Self {
        self.log_y = true;
        self
    }
}

/// Panels laid out in a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// The panels, row by row.
    pub charts: Vec<Chart>,
    /// Panels per row.
    pub columns: usize,
}

impl Figure {
    /// Width of one panel in pixels.
    pub const PANEL_WIDTH: u32 = 560;
    /// Height of one panel in pixels.
    pub const PANEL_HEIGHT: u32 = 380;

    /// A figure with `columns` panels per row (at least one).
    pub fn new(charts: Vec<Chart>, columns: usize) -> Self {
        Self {
            charts,
            columns: columns.max(1),
        }
    }

    /// Renders the figure.
    pub fn render(&self) -> Image {
        let columns = self.columns.min(self.charts.len().max(1));
        let rows = self.charts.len().div_ceil(columns).max(1);
        let mut image = Image::new(
            Self::PANEL_WIDTH * columns as u32,
            Self::PANEL_HEIGHT * rows as u32,
        );
        for (k, chart) in self.charts.iter().enumerate() {
            let x0 = (k % columns) as i64 * i64::from(Self::PANEL_WIDTH);
            let y0 = (k / columns) as i64 * i64::from(Self::PANEL_HEIGHT);
            canvas::draw_chart(
                &mut image,
                chart,
                x0,
                y0,
                Self::PANEL_WIDTH as i64,
                Self::PANEL_HEIGHT as i64,
            );
        }
        image
    }

    /// Renders and writes a PNG atomically (a temporary file in the same folder, then a rename).
    pub fn save_png(&self, path: &Path) -> Result<(), PlotError> {
        self.render().save_png(path)
    }
}
