//! A reader for the numeric matrices of MATLAB v5 `.mat` files (YCB-Video `-meta.mat`):
//! compressed (zlib) and plain elements, either byte order, every numeric storage type, N-d
//! dimensions. Cell, struct, char, sparse and object variables are skipped, not errors.
//! [`write_mat`] writes double arrays in the same format (plain little-endian elements, as
//! `scipy.io.savemat` does without compression).

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use crate::{DataError, read_file};

/// A numeric variable: dimensions and the real part in column-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct MatArray {
    /// Dimensions (at least two, as MATLAB stores them).
    pub dims: Vec<usize>,
    /// Values, first index fastest.
    pub data: Vec<f64>,
}

impl MatArray {
    /// The element at a full index (column-major), `None` outside the dimensions.
    pub fn at(&self, index: &[usize]) -> Option<f64> {
        if index.len() > self.dims.len() && index[self.dims.len()..].iter().any(|&i| i != 0) {
            return None;
        }
        let mut offset = 0;
        let mut stride = 1;
        for (k, &d) in self.dims.iter().enumerate() {
            let i = index.get(k).copied().unwrap_or(0);
            if i >= d {
                return None;
            }
            offset += i * stride;
            stride *= d;
        }
        self.data.get(offset).copied()
    }
}

#[derive(Clone, Copy)]
struct Order {
    little: bool,
}

impl Order {
    fn u32(self, b: &[u8]) -> u32 {
        let a = [b[0], b[1], b[2], b[3]];
        if self.little {
            u32::from_le_bytes(a)
        } else {
            u32::from_be_bytes(a)
        }
    }
}

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;

/// One data element: type, payload, and the bytes it occupied.
fn element(bytes: &[u8], order: Order) -> Result<(u32, &[u8], usize), String> {
    if bytes.len() < 8 {
        return Err(format!(
            "truncated element tag ({} bytes left)",
            bytes.len()
        ));
    }
    let first = order.u32(&bytes[0..4]);
    if first >> 16 != 0 {
        // Small element: 2-byte size, 2-byte type, 4 bytes of data.
        let (kind, size) = (first & 0xffff, (first >> 16) as usize);
        if size > 4 {
            return Err(format!("small element of {size} bytes"));
        }
        return Ok((kind, &bytes[4..4 + size], 8));
    }
    let size = order.u32(&bytes[4..8]) as usize;
    let end = 8usize
        .checked_add(size)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| format!("element of {size} bytes runs past the end"))?;
    let padded = if first == MI_COMPRESSED {
        end
    } else {
        (end.div_ceil(8) * 8).min(bytes.len())
    };
    Ok((first, &bytes[8..end], padded))
}

fn numbers(kind: u32, data: &[u8], order: Order) -> Result<Vec<f64>, String> {
    macro_rules! read {
        ($t:ty, $n:expr) => {
            data.chunks_exact($n)
                .map(|c| {
                    let mut a = [0u8; $n];
                    a.copy_from_slice(c);
                    (if order.little {
                        <$t>::from_le_bytes(a)
                    } else {
                        <$t>::from_be_bytes(a)
                    }) as f64
                })
                .collect()
        };
    }
    Ok(match kind {
        MI_INT8 => data.iter().map(|&b| f64::from(b as i8)).collect(),
        MI_UINT8 => data.iter().map(|&b| f64::from(b)).collect(),
        MI_INT16 => read!(i16, 2),
        MI_UINT16 => read!(u16, 2),
        MI_INT32 => read!(i32, 4),
        MI_UINT32 => read!(u32, 4),
        MI_SINGLE => read!(f32, 4),
        MI_DOUBLE => read!(f64, 8),
        MI_INT64 => read!(i64, 8),
        MI_UINT64 => read!(u64, 8),
        other => return Err(format!("numeric data of element type {other}")),
    })
}

/// Parses one miMATRIX payload; `None` for variables that are not numeric arrays.
fn matrix(payload: &[u8], order: Order) -> Result<Option<(String, MatArray)>, String> {
    let (_, flags, used) = element(payload, order)?;
    if flags.len() < 8 {
        return Err("array flags too short".into());
    }
    let class = order.u32(&flags[0..4]) & 0xff;
    let rest = &payload[used..];
    let (_, dims_raw, used_dims) = element(rest, order)?;
    let dims: Vec<usize> = numbers(MI_INT32, dims_raw, order)?
        .into_iter()
        .map(|d| d.max(0.0) as usize)
        .collect();
    let rest = &rest[used_dims..];
    let (_, name_raw, used_name) = element(rest, order)?;
    let name = String::from_utf8_lossy(name_raw).into_owned();
    // Numeric classes: 6 double, 7 single, 8..=15 integers.
    if !(6..=15).contains(&class) {
        return Ok(None);
    }
    let (kind, real, _) = element(&rest[used_name..], order)?;
    let data = numbers(kind, real, order)?;
    let count: usize = dims.iter().product();
    if data.len() != count {
        return Err(format!(
            "variable `{name}` has {} values for dimensions {dims:?}",
            data.len()
        ));
    }
    Ok(Some((name, MatArray { dims, data })))
}

/// Parses the bytes of a v5 MAT file.
pub fn parse_mat(bytes: &[u8]) -> Result<HashMap<String, MatArray>, String> {
    if bytes.len() < 128 {
        return Err("shorter than the 128-byte MAT header".into());
    }
    if bytes.starts_with(b"\x89HDF") || bytes[..128].windows(4).any(|w| w == b"HDF\r") {
        return Err("a MATLAB v7.3 (HDF5) file; save it with -v7 or scipy.io.savemat".into());
    }
    let order = match &bytes[126..128] {
        b"IM" => Order { little: true },
        b"MI" => Order { little: false },
        other => return Err(format!("not a MAT v5 file (endian indicator {other:?})")),
    };
    let mut out = HashMap::new();
    let mut rest = &bytes[128..];
    while !rest.is_empty() {
        let (kind, payload, used) = element(rest, order)?;
        match kind {
            MI_MATRIX => {
                if let Some((name, array)) = matrix(payload, order)? {
                    out.insert(name, array);
                }
            }
            MI_COMPRESSED => {
                let mut inflated = Vec::new();
                flate2::read::ZlibDecoder::new(payload)
                    .read_to_end(&mut inflated)
                    .map_err(|e| format!("corrupt compressed element: {e}"))?;
                let (inner_kind, inner, _) = element(&inflated, order)?;
                if inner_kind == MI_MATRIX
                    && let Some((name, array)) = matrix(inner, order)?
                {
                    out.insert(name, array);
                }
            }
            _ => {}
        }
        rest = &rest[used..];
    }
    Ok(out)
}

/// Appends one data element: tag, payload and zero padding to 8 bytes.
fn put_element(out: &mut Vec<u8>, kind: u32, payload: &[u8]) {
    out.extend_from_slice(&kind.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(payload);
    out.resize(out.len().div_ceil(8) * 8, 0);
}

/// The bytes of a MAT v5 file holding `variables` as real double arrays (`dims` as MATLAB's,
/// `data` column-major). An array whose data does not fill its dimensions, or a name that is
/// empty, longer than 63 bytes or not an identifier, is an error.
pub fn encode_mat(variables: &[(&str, &MatArray)]) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    let mut text = b"MATLAB 5.0 MAT-file, written by dualpose".to_vec();
    text.resize(116, b' ');
    out.extend_from_slice(&text);
    out.extend_from_slice(&[0; 8]);
    out.extend_from_slice(&0x0100u16.to_le_bytes());
    out.extend_from_slice(b"IM");
    for (name, array) in variables {
        let valid = !name.is_empty()
            && name.len() <= 63
            && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            && name.starts_with(|c: char| c.is_ascii_alphabetic());
        if !valid {
            return Err(format!("`{name}` is not a MATLAB variable name"));
        }
        let dims = if array.dims.len() < 2 {
            vec![array.dims.first().copied().unwrap_or(0), 1]
        } else {
            array.dims.clone()
        };
        if dims.iter().product::<usize>() != array.data.len() {
            return Err(format!(
                "`{name}` has {} values for dimensions {dims:?}",
                array.data.len()
            ));
        }
        let mut payload = Vec::new();
        // Array flags: class mxDOUBLE (6), no complex / global / logical bits.
        let flags: Vec<u8> = [6u32, 0].iter().flat_map(|v| v.to_le_bytes()).collect();
        put_element(&mut payload, MI_UINT32, &flags);
        let dim_bytes: Vec<u8> = dims
            .iter()
            .flat_map(|&d| (d as i32).to_le_bytes())
            .collect();
        put_element(&mut payload, MI_INT32, &dim_bytes);
        put_element(&mut payload, MI_INT8, name.as_bytes());
        let values: Vec<u8> = array.data.iter().flat_map(|v| v.to_le_bytes()).collect();
        put_element(&mut payload, MI_DOUBLE, &values);
        put_element(&mut out, MI_MATRIX, &payload);
    }
    Ok(out)
}

/// Writes `variables` atomically as a MAT v5 file ([`encode_mat`]), naming the file in errors.
pub fn write_mat(path: &Path, variables: &[(&str, &MatArray)]) -> Result<(), DataError> {
    let bytes = encode_mat(variables).map_err(|m| DataError::format(path, m))?;
    crate::write_atomically(path, &bytes)
}

/// Reads the numeric variables of a MAT v5 file.
pub fn read_mat(path: &Path) -> Result<HashMap<String, MatArray>, DataError> {
    parse_mat(&read_file(path)?).map_err(|m| DataError::format(path, m))
}
