//! A pickle reader and writer for the subset numpy uses (protocols 2 to 5): dicts, lists, tuples,
//! ints, floats, strings, bytes, and numpy arrays and scalars with their exact dtype, shape and
//! Fortran order.
//!
//! ```
//! use dualpose_pickle::{NdArray, Value, from_bytes, to_bytes};
//! let value = Value::dict([("scores", Value::Array(NdArray::from_f32(vec![2], &[0.9, 0.5])))]);
//! let bytes = to_bytes(&value, 3).unwrap();
//! let back = from_bytes(&bytes).unwrap();
//! assert_eq!(back.get("scores").unwrap().as_array().unwrap().to_f64().unwrap(), vec![0.9f32 as f64, 0.5]);
//! ```
//!
//! The reader is a stack machine over the opcodes numpy emits. It models exactly these globals and
//! rejects any other with an error naming it: `numpy.core.multiarray._reconstruct` and
//! `numpy._core.multiarray._reconstruct` (with `numpy.ndarray`), `numpy.dtype`,
//! `numpy.core.multiarray.scalar` / `numpy._core.multiarray.scalar`, `_codecs.encode`, and
//! `bytes()` (protocol 2's empty bytes), and `numpy._core.numeric._frombuffer` (numpy's protocol-5
//! arrays).
//! Malformed input of any kind gives a [`PickleError`], never a panic.

mod array;
pub mod fields;
mod reader;
mod value;
mod writer;

pub use array::{Dtype, ElementKind, NdArray};
pub use reader::from_bytes;
pub use value::Value;
pub use writer::to_bytes;

/// Errors from reading or writing a pickle.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PickleError {
    /// The stream ended inside an opcode or before `STOP`.
    #[error("truncated pickle: unexpected end of data at byte {offset}")]
    Truncated {
        /// Byte offset where more data was needed.
        offset: usize,
    },
    /// An opcode this reader does not implement.
    #[error("unsupported pickle opcode 0x{opcode:02x} at byte {offset}")]
    UnknownOpcode {
        /// The opcode byte.
        opcode: u8,
        /// Its offset.
        offset: usize,
    },
    /// A global outside the numpy subset.
    #[error("unsupported global `{module}.{name}` at byte {offset}")]
    UnknownGlobal {
        /// Module of the global.
        module: String,
        /// Name of the global.
        name: String,
        /// Offset of the opcode.
        offset: usize,
    },
    /// A structurally invalid stream (stack underflow, bad memo index, wrong argument types...).
    #[error("malformed pickle at byte {offset}: {message}")]
    Malformed {
        /// Offset of the opcode being executed.
        offset: usize,
        /// What is wrong.
        message: String,
    },
    /// A numpy dtype outside the supported numeric and boolean ones.
    #[error("unsupported numpy dtype {0:?}")]
    UnsupportedDtype(String),
    /// An array accessor was used on an array of the wrong kind or with inconsistent data.
    #[error("array error: {0}")]
    Array(String),
    /// A value the writer cannot express in the requested protocol.
    #[error("cannot write pickle: {0}")]
    Unwritable(String),
}
