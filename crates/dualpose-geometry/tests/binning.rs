//! The spherical binning against the official float32 indices of points near bin edges
//! (`tests/fixtures/spherical/binning_f32.json`, made by `scripts/make_binning_fixture.py` with
//! numpy float32), where a float64 binning rounds the other way.

use dualpose_geometry::spherical::{bin_points, cell_of};

fn fixture() -> serde_json::Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/fixtures/spherical/binning_f32.json"
    );
    let text = std::fs::read_to_string(path).expect("the binning fixture");
    serde_json::from_str(&text).expect("JSON")
}

fn triple(v: &serde_json::Value) -> [f32; 3] {
    let a = v.as_array().expect("3 numbers");
    [0, 1, 2].map(|k| a[k].as_f64().expect("a number") as f32)
}

#[test]
fn indices_equal_numpy_float32_at_bin_edges() {
    let fixture = fixture();
    let cases = fixture["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 2);
    for case in cases {
        let n = case["n"].as_u64().expect("n") as usize;
        let points = case["points"].as_array().expect("points");
        let cells = case["cells"].as_array().expect("cells");
        let radii = case["r"].as_array().expect("r");
        assert!(case["float64_differs"].as_u64().expect("count") > 100);
        let mut wrong = Vec::new();
        for ((p, cell), r) in points.iter().zip(cells).zip(radii) {
            let p = triple(p);
            let want = cell.as_array().expect("cell");
            let want = (
                want[0].as_u64().expect("a") as usize,
                want[1].as_u64().expect("b") as usize,
            );
            let (a, b, radius) = cell_of(p, n);
            if (a, b) != want {
                wrong.push((p, (a, b), want));
            }
            assert_eq!(radius, r.as_f64().expect("r") as f32, "r of {p:?}");
        }
        assert!(
            wrong.is_empty(),
            "n = {n}: {} of {} points in other cells, e.g. {:?}",
            wrong.len(),
            points.len(),
            &wrong[..wrong.len().min(3)]
        );
        // The maps put each point's distance in its cell.
        let p: Vec<[f32; 3]> = points.iter().map(triple).collect();
        let colours = vec![[0.0f32; 3]; p.len()];
        let maps = bin_points(&p[..1], &colours[..1], n);
        let (a, b, r) = cell_of(p[0], n);
        assert_eq!(maps.distance[a * n + b], r);
    }
}
