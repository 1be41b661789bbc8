//! One cache record and its two byte forms ([`RecordForm::Exact`], [`RecordForm::Compact`]):
//! the layout of the module docs of [`crate::cache`], encoded and decoded. Re-exported there.

use serde::{Deserialize, Serialize};

use crate::instance::{Observed, Targets};

/// Bytes of a record's integers and fixed floats.
const FIXED_BYTES: usize = 16 + 16 * 4;

/// One cached instance.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// NOCS class id.
    pub class_id: u8,
    /// Instance id in its image.
    pub instance_id: u8,
    /// Index of the source image in the manifest's `images`.
    pub image: u32,
    /// Network input.
    pub observed: Observed,
    /// Targets (absent for data without ground truth).
    pub targets: Option<Targets>,
}

/// Bytes of one exact record for a grid and point count.
pub fn record_bytes(grid: usize, n_points: usize) -> usize {
    RecordLayout::exact(grid, n_points).bytes()
}

/// How a cache stores the maps and points of a record (`data.cache_form`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RecordForm {
    /// Every value as f32, as the pipeline computed it.
    #[default]
    Exact,
    /// Distances and points as f16, colours as their 8-bit values (exact).
    Compact,
}

impl RecordForm {
    /// Whether this is the exact form (which fingerprints leave out, so caches made before the
    /// compact form existed stay up to date).
    pub fn is_exact(&self) -> bool {
        *self == Self::Exact
    }

    /// The form's code in a shard header.
    pub(super) fn code(self) -> u32 {
        match self {
            Self::Exact => 0,
            Self::Compact => 1,
        }
    }
}

impl std::str::FromStr for RecordForm {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "exact" => Ok(Self::Exact),
            "compact" => Ok(Self::Compact),
            other => Err(format!(
                "unknown record form `{other}` (expected exact or compact)"
            )),
        }
    }
}

impl std::fmt::Display for RecordForm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Exact => "exact",
            Self::Compact => "compact",
        })
    }
}

/// The size and form of a cache's records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordLayout {
    /// How values are stored.
    pub form: RecordForm,
    /// Grid size of the maps.
    pub grid: usize,
    /// Points per record.
    pub n_points: usize,
}

impl RecordLayout {
    /// The exact form.
    pub fn exact(grid: usize, n_points: usize) -> Self {
        Self {
            form: RecordForm::Exact,
            grid,
            n_points,
        }
    }

    /// Bytes of one record.
    pub fn bytes(&self) -> usize {
        let (cells, points) = (self.grid * self.grid, 3 * self.n_points);
        // Both forms keep the points' colours as their 8-bit values (exact).
        FIXED_BYTES
            + points
            + match self.form {
                RecordForm::Exact => 4 * (4 * cells + points),
                RecordForm::Compact => 2 * cells + 3 * cells + 2 * points,
            }
    }

    /// Appends the encoding of `record` (its maps and points of this layout's sizes).
    pub fn encode(&self, record: &Record, out: &mut Vec<u8>) {
        match self.form {
            RecordForm::Exact => encode_record(record, self.grid, self.n_points, out),
            RecordForm::Compact => encode_compact(record, out),
        }
    }

    /// Decodes a record of [`RecordLayout::bytes`] bytes.
    pub fn decode(&self, bytes: &[u8]) -> Record {
        match self.form {
            RecordForm::Exact => decode_record(bytes, self.grid, self.n_points),
            RecordForm::Compact => decode_compact(bytes, self.grid, self.n_points),
        }
    }
}

/// The 8-bit colour a normalised colour value came from (`normalise_colour` inverted).
fn colour_byte(value: f32, channel: usize) -> u8 {
    let raw = value * 255.0 + crate::instance::RGB_MEAN[channel];
    raw.round().clamp(0.0, 255.0) as u8
}

fn encode_fixed(record: &Record, out: &mut Vec<u8>) {
    let o = &record.observed;
    out.extend_from_slice(&[
        record.class_id,
        record.instance_id,
        u8::from(record.targets.is_some()),
        0,
    ]);
    out.extend_from_slice(&record.image.to_le_bytes());
    out.extend_from_slice(&(o.pixel_count as u32).to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    let t = record.targets.unwrap_or(Targets {
        translation: [0.0; 3],
        size: [0.0; 3],
        quaternion: [0.0; 4],
    });
    put_f32s(out, o.centroid.iter().map(|&c| c as f32));
    put_f32s(out, t.translation);
    put_f32s(out, t.size);
    put_f32s(out, t.quaternion);
    put_f32s(out, [0.0; 3]);
}

fn encode_compact(record: &Record, out: &mut Vec<u8>) {
    let o = &record.observed;
    encode_fixed(record, out);
    let half = |v: f32| half::f16::from_f32(v).to_le_bytes();
    out.extend(o.dis.iter().flat_map(|&d| half(d)));
    // An empty cell (distance 0) has colour 0, which is no 8-bit value: it is rebuilt from the
    // distance.
    out.extend(
        o.rgb
            .iter()
            .enumerate()
            .map(|(i, &c)| colour_byte(c, i % 3)),
    );
    out.extend(o.points.iter().flatten().flat_map(|&p| half(p)));
    encode_point_colours(o, out);
}

/// The points' colours as their 8-bit values (the colours are normalised 8-bit values, so this
/// is exact); a record without them (one made in memory) stores the zero colour.
fn encode_point_colours(o: &Observed, out: &mut Vec<u8>) {
    for k in 0..o.points.len() {
        let c = o.colours.get(k).copied().unwrap_or([0.0; 3]);
        out.extend((0..3).map(|j| colour_byte(c[j], j)));
    }
}

/// The `n_points` colours stored at `offset`.
fn decode_point_colours(bytes: &[u8], offset: usize, n_points: usize) -> Vec<[f32; 3]> {
    (0..n_points)
        .map(|k| {
            [0, 1, 2].map(|j| {
                (f32::from(bytes[offset + 3 * k + j]) - crate::instance::RGB_MEAN[j]) / 255.0
            })
        })
        .collect()
}

fn decode_compact(bytes: &[u8], grid: usize, n_points: usize) -> Record {
    let cells = grid * grid;
    let half_at =
        |offset: usize| half::f16::from_le_bytes([bytes[offset], bytes[offset + 1]]).to_f32();
    let mut record = decode_fixed(bytes);
    let dis: Vec<f32> = (0..cells).map(|i| half_at(FIXED_BYTES + 2 * i)).collect();
    let colours = FIXED_BYTES + 2 * cells;
    let rgb = (0..3 * cells)
        .map(|i| {
            if dis[i / 3] == 0.0 {
                0.0
            } else {
                (f32::from(bytes[colours + i]) - crate::instance::RGB_MEAN[i % 3]) / 255.0
            }
        })
        .collect();
    let points_at = colours + 3 * cells;
    let points = (0..n_points)
        .map(|k| [0, 1, 2].map(|j| half_at(points_at + 2 * (3 * k + j))))
        .collect();
    record.observed.dis = dis;
    record.observed.rgb = rgb;
    record.observed.points = points;
    record.observed.colours = decode_point_colours(bytes, points_at + 6 * n_points, n_points);
    record
}

fn put_f32s(out: &mut Vec<u8>, values: impl IntoIterator<Item = f32>) {
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// Encodes a record in the exact form (the maps and points must have the sizes of `grid` and
/// `n_points`).
pub fn encode_record(record: &Record, grid: usize, n_points: usize, out: &mut Vec<u8>) {
    let o = &record.observed;
    debug_assert_eq!(o.dis.len(), grid * grid);
    debug_assert_eq!(o.points.len(), n_points);
    encode_fixed(record, out);
    put_f32s(out, o.dis.iter().copied());
    put_f32s(out, o.rgb.iter().copied());
    put_f32s(out, o.points.iter().flatten().copied());
    encode_point_colours(o, out);
}

fn f32_at(bytes: &[u8], offset: usize) -> f32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&bytes[offset..offset + 4]);
    f32::from_le_bytes(b)
}

pub(super) fn u32_at(bytes: &[u8], offset: usize) -> u32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&bytes[offset..offset + 4]);
    u32::from_le_bytes(b)
}

/// The integers, centroid and targets of a record, with empty maps and points.
fn decode_fixed(bytes: &[u8]) -> Record {
    let fixed: Vec<f32> = (0..16).map(|i| f32_at(bytes, 16 + 4 * i)).collect();
    let targets = (bytes[2] != 0).then(|| Targets {
        translation: [fixed[3], fixed[4], fixed[5]],
        size: [fixed[6], fixed[7], fixed[8]],
        quaternion: [fixed[9], fixed[10], fixed[11], fixed[12]],
    });
    Record {
        class_id: bytes[0],
        instance_id: bytes[1],
        image: u32_at(bytes, 4),
        observed: Observed {
            dis: Vec::new(),
            rgb: Vec::new(),
            points: Vec::new(),
            colours: Vec::new(),
            centroid: dualpose_geometry::nalgebra::Vector3::new(
                f64::from(fixed[0]),
                f64::from(fixed[1]),
                f64::from(fixed[2]),
            ),
            pixel_count: u32_at(bytes, 8) as usize,
        },
        targets,
    }
}

/// Decodes an exact record of `record_bytes(grid, n_points)` bytes.
pub fn decode_record(bytes: &[u8], grid: usize, n_points: usize) -> Record {
    let floats = |offset: usize, n: usize| -> Vec<f32> {
        (0..n).map(|i| f32_at(bytes, offset + 4 * i)).collect()
    };
    let cells = grid * grid;
    let mut record = decode_fixed(bytes);
    record.observed.dis = floats(FIXED_BYTES, cells);
    record.observed.rgb = floats(FIXED_BYTES + 4 * cells, 3 * cells);
    let points_at = FIXED_BYTES + 16 * cells;
    let flat = floats(points_at, 3 * n_points);
    record.observed.points = flat.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    record.observed.colours = decode_point_colours(bytes, points_at + 12 * n_points, n_points);
    record
}
