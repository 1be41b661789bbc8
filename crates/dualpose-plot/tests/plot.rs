//! Rendering produces the lines and text it is asked for, and a valid PNG.

use dualpose_plot::{Chart, Figure, PALETTE, Series};

fn count(image: &dualpose_plot::Image, colour: [u8; 3]) -> usize {
    (0..image.height)
        .flat_map(|y| (0..image.width).map(move |x| (x, y)))
        .filter(|&(x, y)| image.pixel(x, y) == colour)
        .count()
}

#[test]
fn series_are_drawn_in_their_colours_and_nan_breaks_lines() {
    let a = Series::new(
        "rising",
        (0..=10).map(|i| (f64::from(i), f64::from(i))).collect(),
    );
    let b = Series::new("gap", vec![(0.0, 5.0), (5.0, f64::NAN), (10.0, 5.0)]);
    let figure = Figure::new(
        vec![Chart::new("t", "x", "y").with_series(a).with_series(b)],
        1,
    );
    let image = figure.render();
    assert!(
        count(&image, PALETTE[0]) > 300,
        "the diagonal line is drawn"
    );
    // The broken series draws two dots and its legend swatch, not a full line.
    let gap = count(&image, PALETTE[1]);
    assert!(gap > 0 && gap < 120, "{gap} pixels");
}

#[test]
fn grid_of_panels_and_png_round_trip() {
    let charts: Vec<Chart> = (0..3)
        .map(|k| {
            Chart::new(format!("panel {k}"), "x", "y")
                .with_series(Series::new("s", vec![(0.0, 0.0), (1.0, 1.0)]))
        })
        .collect();
    let figure = Figure::new(charts, 2);
    let image = figure.render();
    assert_eq!(
        (image.width, image.height),
        (2 * Figure::PANEL_WIDTH, 2 * Figure::PANEL_HEIGHT)
    );
    let dir = std::env::temp_dir().join(format!("dualpose-plot-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temporary dir");
    let path = dir.join("figure.png");
    figure.save_png(&path).expect("write");
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&path).expect("open"),
    ));
    let reader = decoder.read_info().expect("png header");
    assert_eq!(
        (reader.info().width, reader.info().height),
        (image.width, image.height)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn empty_and_degenerate_charts_render() {
    let flat = Chart::new("flat", "x", "y")
        .with_series(Series::new("c", vec![(1.0, 2.0), (1.0, 2.0)]))
        .with_log_y();
    let figure = Figure::new(vec![Chart::new("empty", "x", "y"), flat], 2);
    let image = figure.render();
    assert!(count(&image, [255, 255, 255]) > 0);
}
