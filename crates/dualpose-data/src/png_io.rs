//! PNG reading (8 and 16 bits, grey, grey-alpha, RGB, RGBA, palette) and atomic writing.

use std::io::{BufReader, Cursor};
use std::path::Path;

use crate::{DataError, read_file, write_atomically};

/// The samples of a decoded PNG, row-major, channels interleaved.
#[derive(Debug, Clone, PartialEq)]
pub enum Samples {
    /// 8-bit samples.
    U8(Vec<u8>),
    /// 16-bit samples (decoded from PNG's big-endian byte pairs).
    U16(Vec<u16>),
}

/// A decoded PNG.
#[derive(Debug, Clone, PartialEq)]
pub struct PngImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Samples per pixel after palette expansion: 1 grey, 2 grey-alpha, 3 RGB, 4 RGBA.
    pub channels: usize,
    /// The samples.
    pub samples: Samples,
}

impl PngImage {
    /// Pixels per image.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// Reads a PNG file; palettes and sub-byte depths are expanded to 8 bits.
pub fn read_png(path: &Path) -> Result<PngImage, DataError> {
    let bytes = read_file(path)?;
    decode_png(&bytes).map_err(|message| DataError::format(path, message))
}

fn decode_png(bytes: &[u8]) -> Result<PngImage, String> {
    let mut decoder = png::Decoder::new(BufReader::new(Cursor::new(bytes)));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder
        .read_info()
        .map_err(|e| format!("not a readable PNG: {e}"))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| "PNG too large to decode".to_string())?;
    let mut buffer = vec![0u8; size];
    let info = reader
        .next_frame(&mut buffer)
        .map_err(|e| format!("corrupt PNG data: {e}"))?;
    buffer.truncate(info.buffer_size());
    let channels = info.color_type.samples();
    let samples = match info.bit_depth {
        png::BitDepth::Sixteen => Samples::U16(
            buffer
                .chunks_exact(2)
                .map(|b| u16::from_be_bytes([b[0], b[1]]))
                .collect(),
        ),
        png::BitDepth::Eight => Samples::U8(buffer),
        other => {
            return Err(format!(
                "unsupported PNG bit depth {other:?} after expansion"
            ));
        }
    };
    Ok(PngImage {
        width: info.width,
        height: info.height,
        channels,
        samples,
    })
}

/// What a PNG's header says, from [`inspect_png`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PngHeader {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Bits per sample as stored (1, 2, 4, 8 or 16).
    pub bit_depth: u8,
    /// Samples per pixel as stored: 1 grey or palette, 2 grey-alpha, 3 RGB, 4 RGBA.
    pub channels: usize,
}

/// Why [`inspect_png`] refused a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PngDefect {
    /// The file ends inside a chunk or before `IEND`.
    Truncated(String),
    /// Not a PNG, or a chunk whose length, type or checksum is wrong.
    Corrupt(String),
}

impl std::fmt::Display for PngDefect {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Truncated(m) | Self::Corrupt(m) => f.write_str(m),
        }
    }
}

/// Checks a PNG's structure without inflating its pixels: the signature, an `IHDR` first, every
/// chunk complete with a matching CRC, and an `IEND` at the end. A file that passes decodes
/// unless its compressed stream itself is damaged under valid checksums.
pub fn inspect_png(bytes: &[u8]) -> Result<PngHeader, PngDefect> {
    const SIGNATURE: &[u8; 8] = b"\x89PNG\r\n\x1a\n";
    if bytes.len() < SIGNATURE.len() {
        return Err(PngDefect::Truncated(format!(
            "{} bytes, shorter than the PNG signature",
            bytes.len()
        )));
    }
    if &bytes[..8] != SIGNATURE {
        return Err(PngDefect::Corrupt("not a PNG (bad signature)".into()));
    }
    let mut at = 8;
    let mut header = None;
    loop {
        let Some(head) = bytes.get(at..at + 8) else {
            return Err(PngDefect::Truncated(format!(
                "ends at byte {} before the IEND chunk",
                bytes.len()
            )));
        };
        let length = u32::from_be_bytes([head[0], head[1], head[2], head[3]]) as usize;
        let kind = [head[4], head[5], head[6], head[7]];
        let name = String::from_utf8_lossy(&kind).into_owned();
        if length > i32::MAX as usize || !kind.iter().all(u8::is_ascii_alphabetic) {
            return Err(PngDefect::Corrupt(format!(
                "a bad chunk header at byte {at}"
            )));
        }
        let end = at + 8 + length + 4;
        let Some(chunk) = bytes.get(at + 4..end) else {
            return Err(PngDefect::Truncated(format!(
                "ends at byte {} inside the {name} chunk at byte {at}",
                bytes.len()
            )));
        };
        let (typed, crc) = chunk.split_at(chunk.len() - 4);
        if crc32fast::hash(typed).to_be_bytes() != crc {
            return Err(PngDefect::Corrupt(format!(
                "the {name} chunk at byte {at} fails its CRC"
            )));
        }
        match (&kind, header) {
            (b"IHDR", None) if length == 13 => header = Some(parse_ihdr(&typed[4..])?),
            (_, None) => {
                return Err(PngDefect::Corrupt(format!(
                    "{name} before IHDR at byte {at}"
                )));
            }
            (b"IEND", Some(h)) => return Ok(h),
            _ => {}
        }
        at = end;
    }
}

fn parse_ihdr(data: &[u8]) -> Result<PngHeader, PngDefect> {
    let word = |k: usize| u32::from_be_bytes([data[k], data[k + 1], data[k + 2], data[k + 3]]);
    let (width, height, bit_depth) = (word(0), word(4), data[8]);
    let channels = match data[9] {
        0 | 3 => 1,
        4 => 2,
        2 => 3,
        6 => 4,
        other => return Err(PngDefect::Corrupt(format!("colour type {other} in IHDR"))),
    };
    if width == 0 || height == 0 || ![1, 2, 4, 8, 16].contains(&bit_depth) {
        return Err(PngDefect::Corrupt(format!(
            "IHDR says {width}x{height} at {bit_depth} bits"
        )));
    }
    Ok(PngHeader {
        width,
        height,
        bit_depth,
        channels,
    })
}

/// Encodes and atomically writes an 8-bit PNG with 1 (grey), 3 (RGB) or 4 (RGBA) channels.
pub fn write_png_u8(
    path: &Path,
    width: u32,
    height: u32,
    channels: usize,
    data: &[u8],
) -> Result<(), DataError> {
    let bytes = encode(width, height, channels, png::BitDepth::Eight, data)
        .map_err(|m| DataError::format(path, m))?;
    write_atomically(path, &bytes)
}

/// Encodes and atomically writes a 16-bit grey PNG.
pub fn write_png_u16(path: &Path, width: u32, height: u32, data: &[u16]) -> Result<(), DataError> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
    let encoded = encode(width, height, 1, png::BitDepth::Sixteen, &bytes)
        .map_err(|m| DataError::format(path, m))?;
    write_atomically(path, &encoded)
}

fn encode(
    width: u32,
    height: u32,
    channels: usize,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<Vec<u8>, String> {
    let color = match channels {
        1 => png::ColorType::Grayscale,
        2 => png::ColorType::GrayscaleAlpha,
        3 => png::ColorType::Rgb,
        4 => png::ColorType::Rgba,
        other => return Err(format!("cannot write a PNG with {other} channels")),
    };
    let bytes_per_sample = if depth == png::BitDepth::Sixteen {
        2
    } else {
        1
    };
    let expected = width as usize * height as usize * channels * bytes_per_sample;
    if data.len() != expected {
        return Err(format!(
            "{} bytes for a {width}x{height}x{channels} image, expected {expected}",
            data.len()
        ));
    }
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(color);
        encoder.set_depth(depth);
        encoder.set_compression(png::Compression::Fast);
        let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
        writer.write_image_data(data).map_err(|e| e.to_string())?;
        writer.finish().map_err(|e| e.to_string())?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sixteen_bit_round_trip() {
        let data = [0u16, 1, 256, 65535, 32001, 7];
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
        let encoded = encode(3, 2, 1, png::BitDepth::Sixteen, &bytes).unwrap();
        let image = decode_png(&encoded).unwrap();
        assert_eq!((image.width, image.height, image.channels), (3, 2, 1));
        assert_eq!(image.samples, Samples::U16(data.to_vec()));
    }

    #[test]
    fn inspection_reads_the_header_and_finds_truncation_and_damage() {
        let encoded = encode(3, 2, 3, png::BitDepth::Eight, &[7; 18]).unwrap();
        let header = inspect_png(&encoded).unwrap();
        assert_eq!((header.width, header.height, header.channels), (3, 2, 3));
        assert_eq!(header.bit_depth, 8);
        for cut in 0..encoded.len() {
            assert!(
                matches!(inspect_png(&encoded[..cut]), Err(PngDefect::Truncated(_))),
                "cut at {cut}"
            );
        }
        for at in 8..encoded.len() {
            let mut damaged = encoded.clone();
            damaged[at] ^= 0x10;
            assert!(inspect_png(&damaged).is_err(), "flipped byte {at}");
        }
        let mut wrong = encoded.clone();
        wrong[0] = b'X';
        assert!(matches!(inspect_png(&wrong), Err(PngDefect::Corrupt(_))));
    }

    #[test]
    fn garbage_is_an_error() {
        assert!(decode_png(b"not a png").unwrap_err().contains("PNG"));
        assert!(encode(2, 2, 3, png::BitDepth::Eight, &[0; 5]).is_err());
    }
}
