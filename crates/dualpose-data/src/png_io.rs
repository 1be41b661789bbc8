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
    fn garbage_is_an_error() {
        assert!(decode_png(b"not a png").unwrap_err().contains("PNG"));
        assert!(encode(2, 2, 3, png::BitDepth::Eight, &[0; 5]).is_err());
    }
}
