//! numpy arrays and dtypes.

use crate::PickleError;

/// The kind of a numpy element type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ElementKind {
    /// `b1` (`?`).
    Bool,
    /// Signed integers `i1`, `i2`, `i4`, `i8`.
    Int,
    /// Unsigned integers `u1`, `u2`, `u4`, `u8`.
    UInt,
    /// Floats `f4`, `f8`.
    Float,
}

/// A numpy dtype: kind, item size in bytes and byte order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dtype {
    /// Element kind.
    pub kind: ElementKind,
    /// Item size in bytes.
    pub size: usize,
    /// Big-endian storage (`>`); little-endian otherwise.
    pub big_endian: bool,
}

impl Dtype {
    /// `float32`.
    pub const F4: Self = Self {
        kind: ElementKind::Float,
        size: 4,
        big_endian: false,
    };
    /// `float64`.
    pub const F8: Self = Self {
        kind: ElementKind::Float,
        size: 8,
        big_endian: false,
    };
    /// `int32`.
    pub const I4: Self = Self {
        kind: ElementKind::Int,
        size: 4,
        big_endian: false,
    };
    /// `int64`.
    pub const I8: Self = Self {
        kind: ElementKind::Int,
        size: 8,
        big_endian: false,
    };
    /// `uint8`.
    pub const U1: Self = Self {
        kind: ElementKind::UInt,
        size: 1,
        big_endian: false,
    };
    /// `bool`.
    pub const B1: Self = Self {
        kind: ElementKind::Bool,
        size: 1,
        big_endian: false,
    };

    /// Parses a numpy type string such as `f4`, `<i8`, `|b1`, `?`, `u1`.
    pub fn parse(text: &str) -> Result<Self, PickleError> {
        let unsupported = || PickleError::UnsupportedDtype(text.to_string());
        let (big_endian, body) = match text.as_bytes().first() {
            Some(b'>') => (true, &text[1..]),
            Some(b'<' | b'|' | b'=') => (false, &text[1..]),
            _ => (false, text),
        };
        if body == "?" {
            return Ok(Self::B1);
        }
        let mut chars = body.chars();
        let kind = match chars.next() {
            Some('b') => ElementKind::Bool,
            Some('i') => ElementKind::Int,
            Some('u') => ElementKind::UInt,
            Some('f') => ElementKind::Float,
            _ => return Err(unsupported()),
        };
        let size: usize = chars.as_str().parse().map_err(|_| unsupported())?;
        let valid = match kind {
            ElementKind::Bool => size == 1,
            ElementKind::Int | ElementKind::UInt => matches!(size, 1 | 2 | 4 | 8),
            ElementKind::Float => matches!(size, 4 | 8),
        };
        if !valid {
            return Err(unsupported());
        }
        Ok(Self {
            kind,
            size,
            big_endian: big_endian && size > 1,
        })
    }

    /// The type string numpy puts in the dtype constructor arguments, e.g. `f4`.
    pub fn type_str(&self) -> String {
        let letter = match self.kind {
            ElementKind::Bool => 'b',
            ElementKind::Int => 'i',
            ElementKind::UInt => 'u',
            ElementKind::Float => 'f',
        };
        format!("{letter}{}", self.size)
    }

    /// The byte-order character of the dtype state: `|` for one-byte types, else `<` or `>`.
    pub fn byte_order_char(&self) -> char {
        if self.size == 1 {
            '|'
        } else if self.big_endian {
            '>'
        } else {
            '<'
        }
    }

    fn read_bytes<const N: usize>(&self, raw: &[u8]) -> [u8; N] {
        let mut b = [0u8; N];
        b.copy_from_slice(&raw[..N]);
        if self.big_endian {
            b.reverse();
        }
        b
    }

    /// Decodes one element (`raw.len() >= size`) as f64.
    fn element_f64(&self, raw: &[u8]) -> f64 {
        match (self.kind, self.size) {
            (ElementKind::Float, 4) => f32::from_le_bytes(self.read_bytes(raw)) as f64,
            (ElementKind::Float, _) => f64::from_le_bytes(self.read_bytes(raw)),
            (ElementKind::Bool, _) => f64::from(u8::from(raw[0] != 0)),
            _ => self.element_i128(raw) as f64,
        }
    }

    /// Decodes one integer or boolean element.
    fn element_i128(&self, raw: &[u8]) -> i128 {
        match (self.kind, self.size) {
            (ElementKind::Bool, _) => i128::from(raw[0] != 0),
            (ElementKind::Int, 1) => i128::from(raw[0] as i8),
            (ElementKind::Int, 2) => i128::from(i16::from_le_bytes(self.read_bytes(raw))),
            (ElementKind::Int, 4) => i128::from(i32::from_le_bytes(self.read_bytes(raw))),
            (ElementKind::Int, _) => i128::from(i64::from_le_bytes(self.read_bytes(raw))),
            (ElementKind::UInt, 1) => i128::from(raw[0]),
            (ElementKind::UInt, 2) => i128::from(u16::from_le_bytes(self.read_bytes(raw))),
            (ElementKind::UInt, 4) => i128::from(u32::from_le_bytes(self.read_bytes(raw))),
            (ElementKind::UInt, _) => i128::from(u64::from_le_bytes(self.read_bytes(raw))),
            (ElementKind::Float, _) => self.element_f64(raw) as i128,
        }
    }
}

/// A numpy array: dtype, shape, memory order and the raw element bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// Element type.
    pub dtype: Dtype,
    /// Shape (empty for a 0-d array).
    pub shape: Vec<usize>,
    /// Column-major raw data.
    pub fortran_order: bool,
    /// `product(shape) * dtype.size` bytes.
    pub data: Vec<u8>,
}

/// Number of elements of a shape, or `None` on overflow.
pub(crate) fn element_count(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

impl NdArray {
    /// Builds an array after checking that the data length matches the shape.
    pub fn new(
        dtype: Dtype,
        shape: Vec<usize>,
        fortran_order: bool,
        data: Vec<u8>,
    ) -> Result<Self, PickleError> {
        let expected = element_count(&shape)
            .and_then(|n| n.checked_mul(dtype.size))
            .ok_or_else(|| PickleError::Array(format!("shape {shape:?} overflows")))?;
        if expected != data.len() {
            return Err(PickleError::Array(format!(
                "shape {shape:?} of {} needs {expected} bytes, got {}",
                dtype.type_str(),
                data.len()
            )));
        }
        Ok(Self {
            dtype,
            shape,
            fortran_order,
            data,
        })
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.data.len() / self.dtype.size.max(1)
    }

    /// Whether the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Byte offset of the element at C-order position `index`.
    fn offset_of(&self, index: usize) -> usize {
        if !self.fortran_order || self.shape.len() < 2 {
            return index * self.dtype.size;
        }
        // Unravel in C order, ravel in Fortran order.
        let mut rest = index;
        let mut position = vec![0; self.shape.len()];
        for (axis, &dim) in self.shape.iter().enumerate().rev() {
            position[axis] = rest % dim;
            rest /= dim;
        }
        let mut offset = 0;
        let mut stride = 1;
        for (axis, &dim) in self.shape.iter().enumerate() {
            offset += position[axis] * stride;
            stride *= dim;
        }
        offset * self.dtype.size
    }

    fn elements(&self) -> impl Iterator<Item = &[u8]> {
        (0..self.len()).map(|i| {
            let o = self.offset_of(i);
            &self.data[o..o + self.dtype.size]
        })
    }

    /// All elements as f64 in C (row-major) order, whatever the dtype.
    pub fn to_f64(&self) -> Result<Vec<f64>, PickleError> {
        Ok(self.elements().map(|e| self.dtype.element_f64(e)).collect())
    }

    /// All elements as i64 in C order; integer and boolean dtypes only.
    pub fn to_i64(&self) -> Result<Vec<i64>, PickleError> {
        if self.dtype.kind == ElementKind::Float {
            return Err(PickleError::Array(format!(
                "expected an integer array, got {}",
                self.dtype.type_str()
            )));
        }
        self.elements()
            .map(|e| {
                i64::try_from(self.dtype.element_i128(e))
                    .map_err(|_| PickleError::Array("u8 value does not fit in i64".to_string()))
            })
            .collect()
    }

    /// All elements as booleans (non-zero is true) in C order; boolean and integer dtypes only.
    pub fn to_bool(&self) -> Result<Vec<bool>, PickleError> {
        if self.dtype.kind == ElementKind::Float {
            return Err(PickleError::Array(format!(
                "expected a boolean array, got {}",
                self.dtype.type_str()
            )));
        }
        Ok(self.elements().map(|e| e.iter().any(|&b| b != 0)).collect())
    }

    fn from_le<const N: usize>(
        dtype: Dtype,
        shape: Vec<usize>,
        values: impl Iterator<Item = [u8; N]>,
    ) -> Self {
        let data: Vec<u8> = values.flatten().collect();
        Self {
            dtype,
            shape,
            fortran_order: false,
            data,
        }
    }

    fn checked_shape(shape: &[usize], len: usize) {
        assert_eq!(
            element_count(shape),
            Some(len),
            "shape {shape:?} does not hold {len} values"
        );
    }

    /// A C-order `float64` array. Panics if `shape` does not hold `values.len()` elements (a
    /// programming error, not a data error).
    pub fn from_f64(shape: Vec<usize>, values: &[f64]) -> Self {
        Self::checked_shape(&shape, values.len());
        Self::from_le(Dtype::F8, shape, values.iter().map(|v| v.to_le_bytes()))
    }

    /// A C-order `float32` array (see [`NdArray::from_f64`] for the shape rule).
    pub fn from_f32(shape: Vec<usize>, values: &[f32]) -> Self {
        Self::checked_shape(&shape, values.len());
        Self::from_le(Dtype::F4, shape, values.iter().map(|v| v.to_le_bytes()))
    }

    /// A C-order `int32` array.
    pub fn from_i32(shape: Vec<usize>, values: &[i32]) -> Self {
        Self::checked_shape(&shape, values.len());
        Self::from_le(Dtype::I4, shape, values.iter().map(|v| v.to_le_bytes()))
    }

    /// A C-order `int64` array.
    pub fn from_i64(shape: Vec<usize>, values: &[i64]) -> Self {
        Self::checked_shape(&shape, values.len());
        Self::from_le(Dtype::I8, shape, values.iter().map(|v| v.to_le_bytes()))
    }

    /// A C-order `uint8` array.
    pub fn from_u8(shape: Vec<usize>, values: &[u8]) -> Self {
        Self::checked_shape(&shape, values.len());
        Self::from_le(Dtype::U1, shape, values.iter().map(|v| [*v]))
    }

    /// A C-order `bool` array.
    pub fn from_bool(shape: Vec<usize>, values: &[bool]) -> Self {
        Self::checked_shape(&shape, values.len());
        Self::from_le(Dtype::B1, shape, values.iter().map(|v| [u8::from(*v)]))
    }
}
