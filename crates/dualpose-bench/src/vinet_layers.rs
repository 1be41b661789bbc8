//! Where VI-Net's batch-1 forward spends its time: every SPA-SConv convolution timed alone
//! (`dualpose_model::vinet::layers::profile`), grouped by shape, with its multiply-adds, bytes
//! and achieved rate.

use serde::Serialize;

use dualpose_model::vinet::layers::profile::ConvTiming;

/// The convolutions of one shape.
#[derive(Debug, Clone, Serialize)]
pub struct ConvShape {
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// The padded input's side.
    pub side: usize,
    /// The stride.
    pub stride: usize,
    /// Convolutions of this shape in one forward.
    pub count: usize,
    /// Their milliseconds together.
    pub ms: f64,
    /// Their share of the forward's time.
    pub share: f64,
    /// Giga multiply-adds per second achieved.
    pub gmacs_per_s: f64,
    /// Multiply-adds per byte moved (float32 input, kernel and output).
    pub macs_per_byte: f64,
}

/// The shapes of `timings` in order of first use, with their share of `forward_ms`.
pub fn group(timings: &[ConvTiming], forward_ms: f64) -> Vec<ConvShape> {
    let mut shapes: Vec<(ConvShape, f64, f64)> = Vec::new();
    for t in timings {
        let key = (
            t.input[1],
            t.output[1],
            t.input[2],
            t.input[2] / t.output[2].max(1),
        );
        let found = shapes
            .iter_mut()
            .find(|(s, _, _)| (s.c_in, s.c_out, s.side, s.stride) == key);
        let (shape, macs, bytes) = match found {
            Some(entry) => entry,
            None => {
                shapes.push((
                    ConvShape {
                        c_in: key.0,
                        c_out: key.1,
                        side: key.2,
                        stride: key.3,
                        count: 0,
                        ms: 0.0,
                        share: 0.0,
                        gmacs_per_s: 0.0,
                        macs_per_byte: 0.0,
                    },
                    0.0,
                    0.0,
                ));
                shapes.last_mut().expect("just pushed")
            }
        };
        shape.count += 1;
        shape.ms += t.seconds * 1e3;
        *macs += t.macs();
        *bytes += t.bytes();
    }
    shapes
        .into_iter()
        .map(|(mut shape, macs, bytes)| {
            shape.share = shape.ms / forward_ms.max(1e-12);
            shape.gmacs_per_s = macs / (shape.ms * 1e-3).max(1e-12) / 1e9;
            shape.macs_per_byte = macs / bytes.max(1.0);
            shape
        })
        .collect()
}

/// The table of `shapes`, Markdown.
pub fn table(shapes: &[ConvShape]) -> String {
    let mut out = String::from(
        "| C_in | C_out | padded side | stride | count | ms | share | GMAC/s | MAC/byte |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for s in shapes {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.2} | {:.1} % | {:.1} | {:.1} |\n",
            s.c_in,
            s.c_out,
            s.side,
            s.stride,
            s.count,
            s.ms,
            100.0 * s.share,
            s.gmacs_per_s,
            s.macs_per_byte
        ));
    }
    out
}
