//! A pickle writer that emits numpy's opcode streams (protocols 2 and 3).

use crate::PickleError;
use crate::array::{Dtype, NdArray};
use crate::value::Value;

/// Items per `APPENDS` / `SETITEMS` batch, as CPython.
const BATCH: usize = 1000;

/// Serialises a value as a pickle of protocol 2 or 3 that numpy (any version) loads. Arrays are
/// written as `numpy.core.multiarray._reconstruct` + `BUILD`, as numpy 1.x does.
pub fn to_bytes(value: &Value, protocol: u8) -> Result<Vec<u8>, PickleError> {
    if !(2..=3).contains(&protocol) {
        return Err(PickleError::Unwritable(format!(
            "protocol {protocol} (supported: 2, 3)"
        )));
    }
    let mut w = Writer {
        out: vec![0x80, protocol],
        protocol,
    };
    w.value(value)?;
    w.out.push(b'.');
    Ok(w.out)
}

struct Writer {
    out: Vec<u8>,
    protocol: u8,
}

impl Writer {
    fn global(&mut self, module: &str, name: &str) {
        self.out.push(b'c');
        self.out.extend_from_slice(module.as_bytes());
        self.out.push(b'\n');
        self.out.extend_from_slice(name.as_bytes());
        self.out.push(b'\n');
    }

    fn int(&mut self, v: i64) {
        if (0..256).contains(&v) {
            self.out.extend_from_slice(&[b'K', v as u8]);
        } else if (0..65536).contains(&v) {
            self.out.push(b'M');
            self.out.extend_from_slice(&(v as u16).to_le_bytes());
        } else if let Ok(small) = i32::try_from(v) {
            self.out.push(b'J');
            self.out.extend_from_slice(&small.to_le_bytes());
        } else {
            // LONG1 with the shortest two's-complement encoding.
            let bytes = v.to_le_bytes();
            let mut n = 8;
            while n > 1 {
                let (last, prev) = (bytes[n - 1], bytes[n - 2]);
                if (last == 0 && prev & 0x80 == 0) || (last == 0xff && prev & 0x80 != 0) {
                    n -= 1;
                } else {
                    break;
                }
            }
            self.out.extend_from_slice(&[0x8a, n as u8]);
            self.out.extend_from_slice(&bytes[..n]);
        }
    }

    fn string(&mut self, s: &str) -> Result<(), PickleError> {
        let len = u32::try_from(s.len())
            .map_err(|_| PickleError::Unwritable("string over 4 GiB".to_string()))?;
        self.out.push(b'X');
        self.out.extend_from_slice(&len.to_le_bytes());
        self.out.extend_from_slice(s.as_bytes());
        Ok(())
    }

    fn bytes(&mut self, b: &[u8]) -> Result<(), PickleError> {
        if self.protocol >= 3 {
            if b.len() < 256 {
                self.out.extend_from_slice(&[b'C', b.len() as u8]);
            } else {
                let len = u32::try_from(b.len())
                    .map_err(|_| PickleError::Unwritable("bytes over 4 GiB".to_string()))?;
                self.out.push(b'B');
                self.out.extend_from_slice(&len.to_le_bytes());
            }
            self.out.extend_from_slice(b);
            Ok(())
        } else {
            // Protocol 2 has no bytes type: `_codecs.encode(<latin-1 str>, 'latin1')`.
            self.global("_codecs", "encode");
            let text: String = b.iter().map(|&c| char::from(c)).collect();
            self.string(&text)?;
            self.string("latin1")?;
            self.out.push(0x86);
            self.out.push(b'R');
            Ok(())
        }
    }

    fn dtype(&mut self, dtype: &Dtype) -> Result<(), PickleError> {
        self.global("numpy", "dtype");
        self.string(&dtype.type_str())?;
        self.out.extend_from_slice(&[0x89, 0x88, 0x87, b'R']);
        self.out.push(b'(');
        self.int(3);
        self.string(&dtype.byte_order_char().to_string())?;
        self.out.extend_from_slice(b"NNN");
        self.out.push(b'J');
        self.out.extend_from_slice(&(-1i32).to_le_bytes());
        self.out.push(b'J');
        self.out.extend_from_slice(&(-1i32).to_le_bytes());
        self.int(0);
        self.out.extend_from_slice(b"tb");
        Ok(())
    }

    fn array(&mut self, array: &NdArray) -> Result<(), PickleError> {
        self.global("numpy.core.multiarray", "_reconstruct");
        self.global("numpy", "ndarray");
        self.int(0);
        self.out.push(0x85);
        self.bytes(b"b")?;
        self.out.extend_from_slice(&[0x87, b'R']);
        self.out.push(b'(');
        self.int(1);
        self.tuple_of_ints(&array.shape)?;
        self.dtype(&array.dtype)?;
        self.out.push(if array.fortran_order { 0x88 } else { 0x89 });
        self.bytes(&array.data)?;
        self.out.extend_from_slice(b"tb");
        Ok(())
    }

    fn tuple_of_ints(&mut self, dims: &[usize]) -> Result<(), PickleError> {
        let values = dims
            .iter()
            .map(|&d| i64::try_from(d).map(Value::Int))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| PickleError::Unwritable("dimension over i64".to_string()))?;
        self.tuple(&values)
    }

    fn tuple(&mut self, items: &[Value]) -> Result<(), PickleError> {
        match items.len() {
            0 => self.out.push(b')'),
            1..=3 => {
                for item in items {
                    self.value(item)?;
                }
                self.out.push(0x84 + items.len() as u8);
            }
            _ => {
                self.out.push(b'(');
                for item in items {
                    self.value(item)?;
                }
                self.out.push(b't');
            }
        }
        Ok(())
    }

    fn value(&mut self, value: &Value) -> Result<(), PickleError> {
        match value {
            Value::None => self.out.push(b'N'),
            Value::Bool(b) => self.out.push(if *b { 0x88 } else { 0x89 }),
            Value::Int(i) => self.int(*i),
            Value::Float(f) => {
                self.out.push(b'G');
                self.out.extend_from_slice(&f.to_be_bytes());
            }
            Value::Str(s) => self.string(s)?,
            Value::Bytes(b) => self.bytes(b)?,
            Value::Tuple(items) => self.tuple(items)?,
            Value::List(items) => {
                self.out.push(b']');
                for chunk in items.chunks(BATCH) {
                    if let [single] = chunk {
                        self.value(single)?;
                        self.out.push(b'a');
                    } else {
                        self.out.push(b'(');
                        for item in chunk {
                            self.value(item)?;
                        }
                        self.out.push(b'e');
                    }
                }
            }
            Value::Dict(items) => {
                self.out.push(b'}');
                for chunk in items.chunks(BATCH) {
                    if let [(k, v)] = chunk {
                        self.value(k)?;
                        self.value(v)?;
                        self.out.push(b's');
                    } else {
                        self.out.push(b'(');
                        for (k, v) in chunk {
                            self.value(k)?;
                            self.value(v)?;
                        }
                        self.out.push(b'u');
                    }
                }
            }
            Value::Array(array) => self.array(array)?,
            Value::Scalar(scalar) => {
                if !scalar.shape.is_empty() {
                    return Err(PickleError::Unwritable(
                        "a numpy scalar must have an empty shape".to_string(),
                    ));
                }
                self.global("numpy.core.multiarray", "scalar");
                self.dtype(&scalar.dtype)?;
                self.bytes(&scalar.data)?;
                self.out.extend_from_slice(&[0x86, b'R']);
            }
        }
        Ok(())
    }
}
