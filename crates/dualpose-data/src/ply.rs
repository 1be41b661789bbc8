//! Vertices of PLY files (ASCII, binary little- and big-endian), as LineMOD's `obj_XX.ply`.

use std::path::Path;

use dualpose_geometry::nalgebra::Vector3;

use crate::{DataError, read_file};

#[derive(Clone, Copy, PartialEq)]
enum Format {
    Ascii,
    Little,
    Big,
}

fn type_size(name: &str) -> Option<usize> {
    Some(match name {
        "char" | "int8" | "uchar" | "uint8" => 1,
        "short" | "int16" | "ushort" | "uint16" => 2,
        "int" | "int32" | "uint" | "uint32" | "float" | "float32" => 4,
        "double" | "float64" => 8,
        _ => return None,
    })
}

fn read_scalar(bytes: &[u8], kind: &str, format: Format) -> f64 {
    macro_rules! get {
        ($t:ty, $n:expr) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&bytes[..$n]);
            (if format == Format::Big {
                <$t>::from_be_bytes(a)
            } else {
                <$t>::from_le_bytes(a)
            }) as f64
        }};
    }
    match kind {
        "char" | "int8" => f64::from(bytes[0] as i8),
        "uchar" | "uint8" => f64::from(bytes[0]),
        "short" | "int16" => get!(i16, 2),
        "ushort" | "uint16" => get!(u16, 2),
        "int" | "int32" => get!(i32, 4),
        "uint" | "uint32" => get!(u32, 4),
        "float" | "float32" => get!(f32, 4),
        _ => get!(f64, 8),
    }
}

/// An ASCII PLY of `points` as vertices (`x, y, z` floats, no faces), as LineMOD's models hold
/// them for scoring (the file's units are the caller's; LineMOD: millimetres).
pub fn format_ply_vertices(points: &[Vector3<f64>]) -> String {
    let mut out = format!(
        "ply\nformat ascii 1.0\ncomment written by dualpose\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        points.len()
    );
    for p in points {
        out.push_str(&format!("{:.4} {:.4} {:.4}\n", p.x, p.y, p.z));
    }
    out
}

/// The `x, y, z` of every vertex (the file's units; LineMOD: millimetres). The vertex element
/// must come first in binary files.
pub fn read_ply_vertices(path: &Path) -> Result<Vec<Vector3<f64>>, DataError> {
    let bytes = read_file(path)?;
    parse_ply(&bytes).map_err(|m| DataError::format(path, m))
}

fn parse_ply(bytes: &[u8]) -> Result<Vec<Vector3<f64>>, String> {
    let end = bytes
        .windows(10)
        .position(|w| w == b"end_header")
        .ok_or("no end_header")?;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "header is not text")?;
    let header = PlyHeader::parse(header)?;
    let mut body = &bytes[end + 10..];
    if body.first() == Some(&b'\r') {
        body = &body[1..];
    }
    if body.first() == Some(&b'\n') {
        body = &body[1..];
    }
    if header.format == Format::Ascii {
        header.ascii_vertices(body)
    } else {
        header.binary_vertices(body)
    }
}

/// What the header says about the vertices.
struct PlyHeader {
    format: Format,
    /// Vertices declared.
    count: usize,
    /// The first element's name (binary files must list the vertex element first).
    first_element: Option<String>,
    /// The vertex element's `(type, name)` properties, in order.
    properties: Vec<(String, String)>,
}

impl PlyHeader {
    /// Parses the header text before `end_header`.
    fn parse(header: &str) -> Result<Self, String> {
        let mut lines = header.lines();
        if lines.next().map(str::trim) != Some("ply") {
            return Err("not a PLY file (first line is not `ply`)".into());
        }
        let mut format = None;
        let mut vertices = None;
        let mut first_element: Option<String> = None;
        let mut properties: Vec<(String, String)> = Vec::new();
        let mut in_vertex = false;
        for line in lines {
            let f: Vec<&str> = line.split_whitespace().collect();
            match f.as_slice() {
                ["format", kind, _] => {
                    format = Some(match *kind {
                        "ascii" => Format::Ascii,
                        "binary_little_endian" => Format::Little,
                        "binary_big_endian" => Format::Big,
                        other => return Err(format!("unknown format `{other}`")),
                    })
                }
                ["element", name, count] => {
                    first_element.get_or_insert_with(|| (*name).to_string());
                    in_vertex = *name == "vertex";
                    if in_vertex {
                        vertices = Some(
                            count
                                .parse::<usize>()
                                .map_err(|_| format!("vertex count `{count}`"))?,
                        );
                    }
                }
                ["property", "list", ..] if in_vertex => {
                    return Err("list property in the vertex element".into());
                }
                ["property", kind, name] if in_vertex => {
                    properties.push(((*kind).to_string(), (*name).to_string()))
                }
                _ => {}
            }
        }
        Ok(Self {
            format: format.ok_or("no format line")?,
            count: vertices.ok_or("no vertex element")?,
            first_element,
            properties,
        })
    }

    /// The indices of the `x`, `y` and `z` properties.
    fn axes(&self) -> Result<(usize, usize, usize), String> {
        let index = |axis: &str| {
            self.properties
                .iter()
                .position(|(_, n)| n == axis)
                .ok_or_else(|| format!("vertex property `{axis}` missing"))
        };
        Ok((index("x")?, index("y")?, index("z")?))
    }

    /// The vertices of an ASCII body.
    fn ascii_vertices(&self, body: &[u8]) -> Result<Vec<Vector3<f64>>, String> {
        let (ix, iy, iz) = self.axes()?;
        let count = self.count;
        let mut out = Vec::with_capacity(count.min(10_000_000));
        let text = std::str::from_utf8(body).map_err(|_| "vertex data is not text")?;
        let mut rows = text.lines().filter(|l| !l.trim().is_empty());
        for k in 0..count {
            let row = rows
                .next()
                .ok_or_else(|| format!("{count} vertices declared, {k} found"))?;
            let v: Vec<f64> = row
                .split_whitespace()
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|_| format!("vertex {k}: not numbers"))?;
            if v.len() < self.properties.len() {
                return Err(format!(
                    "vertex {k}: {} values for {} properties",
                    v.len(),
                    self.properties.len()
                ));
            }
            out.push(Vector3::new(v[ix], v[iy], v[iz]));
        }
        Ok(out)
    }

    /// The vertices of a binary body (the vertex element first).
    fn binary_vertices(&self, body: &[u8]) -> Result<Vec<Vector3<f64>>, String> {
        let (ix, iy, iz) = self.axes()?;
        let count = self.count;
        if self.first_element.as_deref() != Some("vertex") {
            return Err("binary files must list the vertex element first".into());
        }
        let sizes: Vec<usize> = self
            .properties
            .iter()
            .map(|(k, _)| type_size(k).ok_or_else(|| format!("property type `{k}`")))
            .collect::<Result<_, _>>()?;
        let stride: usize = sizes.iter().sum();
        let offsets: Vec<usize> = sizes
            .iter()
            .scan(0, |o, s| {
                let here = *o;
                *o += s;
                Some(here)
            })
            .collect();
        if body.len() < count.saturating_mul(stride) {
            return Err(format!(
                "{count} vertices of {stride} bytes do not fit the file"
            ));
        }
        let mut out = Vec::with_capacity(count.min(10_000_000));
        for k in 0..count {
            let row = &body[k * stride..(k + 1) * stride];
            let get =
                |i: usize| read_scalar(&row[offsets[i]..], &self.properties[i].0, self.format);
            out.push(Vector3::new(get(ix), get(iy), get(iz)));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_and_binary() {
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n1 2 3 255\n-4 5.5 6 0\n3 0 1 1\n";
        let v = parse_ply(ascii).unwrap();
        assert_eq!(v[1], Vector3::new(-4.0, 5.5, 6.0));
        let mut binary = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty double x\nproperty float y\nproperty float z\nend_header\n".to_vec();
        binary.extend(1.5f64.to_le_bytes());
        binary.extend(2.5f32.to_le_bytes());
        binary.extend((-3.0f32).to_le_bytes());
        assert_eq!(
            parse_ply(&binary).unwrap(),
            vec![Vector3::new(1.5, 2.5, -3.0)]
        );
        binary.truncate(binary.len() - 2);
        assert!(parse_ply(&binary).unwrap_err().contains("do not fit"));
        assert!(parse_ply(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n").unwrap_err().contains("1 found"));
    }
}
