//! The pickle stack machine.

use std::collections::{HashMap, HashSet};

use crate::PickleError;
use crate::array::{Dtype, NdArray, element_count};
use crate::value::Value;

/// The globals this reader models.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Global {
    Reconstruct,
    NdArrayType,
    DtypeConstructor,
    ScalarConstructor,
    CodecsEncode,
    /// `__builtin__.bytes` / `builtins.bytes`: protocol 2 writes an empty bytes object as `bytes()`.
    Bytes,
    /// `numpy._core.numeric._frombuffer(buffer, dtype, shape, order)`: numpy's protocol-5 arrays.
    FromBuffer,
}

impl Global {
    fn resolve(module: &str, name: &str) -> Option<Self> {
        match (module, name) {
            ("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct") => {
                Some(Self::Reconstruct)
            }
            ("numpy.core.multiarray" | "numpy._core.multiarray", "scalar") => {
                Some(Self::ScalarConstructor)
            }
            ("numpy", "ndarray") => Some(Self::NdArrayType),
            ("numpy", "dtype") => Some(Self::DtypeConstructor),
            ("_codecs", "encode") => Some(Self::CodecsEncode),
            ("__builtin__" | "builtins", "bytes") => Some(Self::Bytes),
            ("numpy.core.numeric" | "numpy._core.numeric", "_frombuffer") => Some(Self::FromBuffer),
            _ => None,
        }
    }
}

/// Objects on the stack: finished values plus the intermediate states of numpy reconstruction.
#[derive(Debug, Clone)]
enum Object {
    Value(Value),
    Mark,
    Global(Global),
    /// `_reconstruct(ndarray, (0,), b'b')`, waiting for its `BUILD` state.
    EmptyArray,
    /// `dtype('f4', False, True)`; `BUILD` sets the byte order.
    Dtype(Dtype),
    /// A tuple holding numpy internals (reduce arguments, array state).
    Tuple(Vec<Object>),
}

#[derive(Debug, Clone)]
struct Slot {
    object: Object,
    id: u64,
}

struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    op_offset: usize,
    stack: Vec<Slot>,
    memo: HashMap<u32, Slot>,
    memoised_ids: HashSet<u64>,
    next_id: u64,
}

/// Parses a pickle into a [`Value`].
pub fn from_bytes(data: &[u8]) -> Result<Value, PickleError> {
    let mut machine = Machine {
        data,
        pos: 0,
        op_offset: 0,
        stack: Vec::new(),
        memo: HashMap::new(),
        memoised_ids: HashSet::new(),
        next_id: 0,
    };
    machine.run()
}

fn expect_value(object: Object, offset: usize, what: &str) -> Result<Value, PickleError> {
    match object {
        Object::Value(v) => Ok(v),
        Object::Mark => Err(malformed(
            offset,
            format!("a MARK cannot be used as {what}"),
        )),
        Object::Global(g) => Err(malformed(
            offset,
            format!("the global {g:?} cannot be used as {what}"),
        )),
        Object::EmptyArray => Err(malformed(
            offset,
            format!("an unbuilt numpy array cannot be used as {what}"),
        )),
        Object::Dtype(_) => Err(malformed(
            offset,
            format!("a numpy dtype cannot be used as {what}"),
        )),
        Object::Tuple(_) => Err(malformed(
            offset,
            format!("a tuple of numpy internals cannot be used as {what}"),
        )),
    }
}

fn malformed(offset: usize, message: impl Into<String>) -> PickleError {
    PickleError::Malformed {
        offset,
        message: message.into(),
    }
}

impl Machine<'_> {
    fn err(&self, message: impl Into<String>) -> PickleError {
        malformed(self.op_offset, message)
    }

    fn take(&mut self, n: usize) -> Result<&[u8], PickleError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        let Some(end) = end else {
            return Err(PickleError::Truncated {
                offset: self.data.len(),
            });
        };
        let slice = &self.data[self.pos..end];
        self.pos = end;
        Ok(slice)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], PickleError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    fn length_u32(&mut self) -> Result<usize, PickleError> {
        Ok(u32::from_le_bytes(self.array()?) as usize)
    }

    fn length_u64(&mut self) -> Result<usize, PickleError> {
        let n = u64::from_le_bytes(self.array()?);
        usize::try_from(n).map_err(|_| PickleError::Truncated {
            offset: self.data.len(),
        })
    }

    fn line(&mut self) -> Result<String, PickleError> {
        let rest = &self.data[self.pos..];
        let Some(end) = rest.iter().position(|&b| b == b'\n') else {
            return Err(PickleError::Truncated {
                offset: self.data.len(),
            });
        };
        let text = std::str::from_utf8(&rest[..end])
            .map_err(|_| self.err("GLOBAL name is not UTF-8"))?
            .to_string();
        self.pos += end + 1;
        Ok(text)
    }

    fn utf8(&mut self, n: usize) -> Result<Value, PickleError> {
        let bytes = self.take(n)?;
        match std::str::from_utf8(bytes) {
            Ok(s) => Ok(Value::Str(s.to_string())),
            Err(_) => Err(self.err("string is not valid UTF-8")),
        }
    }

    fn push(&mut self, object: Object) {
        self.next_id += 1;
        self.stack.push(Slot {
            object,
            id: self.next_id,
        });
    }

    fn push_value(&mut self, value: Value) {
        self.push(Object::Value(value));
    }

    /// Pops the top slot; a memoised object leaving the stack refreshes its memo entries, so that
    /// later `BINGET`s see the finished object (as Python's shared references would).
    fn pop_slot(&mut self) -> Result<Slot, PickleError> {
        let slot = self
            .stack
            .pop()
            .ok_or_else(|| self.err("stack underflow"))?;
        if matches!(slot.object, Object::Mark) {
            return Err(self.err("unexpected MARK on the stack"));
        }
        self.refresh_memo(&slot);
        Ok(slot)
    }

    fn refresh_memo(&mut self, slot: &Slot) {
        if self.memoised_ids.contains(&slot.id) {
            for entry in self.memo.values_mut() {
                if entry.id == slot.id {
                    entry.object = slot.object.clone();
                }
            }
        }
    }

    fn pop(&mut self) -> Result<Object, PickleError> {
        Ok(self.pop_slot()?.object)
    }

    fn pop_value(&mut self, what: &str) -> Result<Value, PickleError> {
        let object = self.pop()?;
        expect_value(object, self.op_offset, what)
    }

    /// Pops everything above the topmost MARK, and the MARK.
    fn pop_to_mark(&mut self) -> Result<Vec<Object>, PickleError> {
        let mark = self
            .stack
            .iter()
            .rposition(|s| matches!(s.object, Object::Mark))
            .ok_or_else(|| self.err("no MARK on the stack"))?;
        let slots: Vec<Slot> = self.stack.drain(mark + 1..).collect();
        self.stack.pop();
        for slot in &slots {
            self.refresh_memo(slot);
        }
        Ok(slots.into_iter().map(|s| s.object).collect())
    }

    fn values_to_mark(&mut self, what: &str) -> Result<Vec<Value>, PickleError> {
        let offset = self.op_offset;
        self.pop_to_mark()?
            .into_iter()
            .map(|o| expect_value(o, offset, what))
            .collect()
    }

    fn top_mut(&mut self) -> Result<&mut Object, PickleError> {
        let offset = self.op_offset;
        self.stack
            .last_mut()
            .map(|s| &mut s.object)
            .ok_or_else(|| malformed(offset, "stack underflow"))
    }

    fn memo_put(&mut self, index: u32) -> Result<(), PickleError> {
        let slot = self
            .stack
            .last()
            .cloned()
            .ok_or_else(|| self.err("memo put on an empty stack"))?;
        if matches!(slot.object, Object::Mark) {
            return Err(self.err("cannot memoise a MARK"));
        }
        self.memoised_ids.insert(slot.id);
        self.memo.insert(index, slot);
        Ok(())
    }

    fn memo_get(&mut self, index: u32) -> Result<(), PickleError> {
        let slot = self
            .memo
            .get(&index)
            .cloned()
            .ok_or_else(|| self.err(format!("memo index {index} is not set")))?;
        self.stack.push(slot);
        Ok(())
    }

    fn append(&mut self, items: Vec<Value>) -> Result<(), PickleError> {
        match self.top_mut()? {
            Object::Value(Value::List(list)) => {
                list.extend(items);
                Ok(())
            }
            _ => Err(self.err("APPEND target is not a list")),
        }
    }

    fn set_items(&mut self, items: Vec<Value>) -> Result<(), PickleError> {
        if !items.len().is_multiple_of(2) {
            return Err(self.err("SETITEMS with an odd number of items"));
        }
        match self.top_mut()? {
            Object::Value(Value::Dict(dict)) => {
                let mut iter = items.into_iter();
                while let (Some(k), Some(v)) = (iter.next(), iter.next()) {
                    if let Some(existing) = dict.iter_mut().find(|(key, _)| *key == k) {
                        existing.1 = v;
                    } else {
                        dict.push((k, v));
                    }
                }
                Ok(())
            }
            _ => Err(self.err("SETITEM target is not a dict")),
        }
    }

    fn run(&mut self) -> Result<Value, PickleError> {
        loop {
            self.op_offset = self.pos;
            let opcode = self.u8()?;
            match opcode {
                0x80 => {
                    let protocol = self.u8()?;
                    if protocol > 5 {
                        return Err(self.err(format!("unsupported protocol {protocol}")));
                    }
                }
                0x95 => {
                    self.array::<8>()?;
                }
                b'.' => {
                    let value = self.pop_value("the result")?;
                    return Ok(value);
                }
                other => {
                    let handled = self.container_op(other)?
                        || self.scalar_op(other)?
                        || self.text_op(other)?
                        || self.memo_op(other)?
                        || self.object_op(other)?;
                    if !handled {
                        return Err(PickleError::UnknownOpcode {
                            opcode: other,
                            offset: self.op_offset,
                        });
                    }
                }
            }
        }
    }

    /// Marks, tuples, lists and dicts (their building opcodes). Whether `opcode` is one of them.
    fn container_op(&mut self, opcode: u8) -> Result<bool, PickleError> {
        match opcode {
            b'(' => self.push(Object::Mark),
            b'0' => {
                self.pop()?;
            }
            b'1' => {
                self.pop_to_mark()?;
            }
            b'}' => self.push_value(Value::Dict(Vec::new())),
            b']' => self.push_value(Value::List(Vec::new())),
            b')' => self.push_value(Value::Tuple(Vec::new())),
            b't' => {
                let items = self.pop_to_mark()?;
                self.push_tuple(items);
            }
            0x85..=0x87 => {
                let n = usize::from(opcode - 0x84);
                let mut items = Vec::with_capacity(n);
                for _ in 0..n {
                    items.push(self.pop()?);
                }
                items.reverse();
                self.push_tuple(items);
            }
            b's' => {
                let value = self.pop_value("a dict value")?;
                let key = self.pop_value("a dict key")?;
                self.set_items(vec![key, value])?;
            }
            b'u' => {
                let items = self.values_to_mark("a dict item")?;
                self.set_items(items)?;
            }
            b'a' => {
                let item = self.pop_value("a list item")?;
                self.append(vec![item])?;
            }
            b'e' => {
                let items = self.values_to_mark("a list item")?;
                self.append(items)?;
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// Integers, floats, `None` and booleans. Whether `opcode` is one of them.
    fn scalar_op(&mut self, opcode: u8) -> Result<bool, PickleError> {
        match opcode {
            b'J' => {
                let v = i32::from_le_bytes(self.array()?);
                self.push_value(Value::Int(i64::from(v)));
            }
            b'K' => {
                let v = self.u8()?;
                self.push_value(Value::Int(i64::from(v)));
            }
            b'M' => {
                let v = u16::from_le_bytes(self.array()?);
                self.push_value(Value::Int(i64::from(v)));
            }
            0x8a | 0x8b => {
                let n = if opcode == 0x8a {
                    usize::from(self.u8()?)
                } else {
                    self.length_u32()?
                };
                let bytes = self.take(n)?.to_vec();
                let value = self.long(&bytes)?;
                self.push_value(Value::Int(value));
            }
            b'G' => {
                let v = f64::from_be_bytes(self.array()?);
                self.push_value(Value::Float(v));
            }
            b'N' => self.push_value(Value::None),
            0x88 => self.push_value(Value::Bool(true)),
            0x89 => self.push_value(Value::Bool(false)),
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// Strings and byte strings. Whether `opcode` is one of them.
    fn text_op(&mut self, opcode: u8) -> Result<bool, PickleError> {
        match opcode {
            0x8c => {
                let n = usize::from(self.u8()?);
                let v = self.utf8(n)?;
                self.push_value(v);
            }
            b'X' => {
                let n = self.length_u32()?;
                let v = self.utf8(n)?;
                self.push_value(v);
            }
            0x8d => {
                let n = self.length_u64()?;
                let v = self.utf8(n)?;
                self.push_value(v);
            }
            b'U' | b'T' => {
                let n = if opcode == b'U' {
                    usize::from(self.u8()?)
                } else {
                    let n = i32::from_le_bytes(self.array()?);
                    usize::try_from(n).map_err(|_| self.err("negative BINSTRING length"))?
                };
                let bytes = self.take(n)?.to_vec();
                self.push_value(Value::Bytes(bytes));
            }
            b'C' | b'B' | 0x8e | 0x96 => {
                let n = match opcode {
                    b'C' => usize::from(self.u8()?),
                    b'B' => self.length_u32()?,
                    _ => self.length_u64()?,
                };
                let bytes = self.take(n)?.to_vec();
                self.push_value(Value::Bytes(bytes));
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// The memo: `PUT`, `MEMOIZE` and `GET`. Whether `opcode` is one of them.
    fn memo_op(&mut self, opcode: u8) -> Result<bool, PickleError> {
        match opcode {
            b'q' => {
                let i = self.u8()?;
                self.memo_put(u32::from(i))?;
            }
            b'r' => {
                let i = u32::from_le_bytes(self.array()?);
                self.memo_put(i)?;
            }
            0x94 => {
                let i = u32::try_from(self.memo.len()).map_err(|_| self.err("memo overflow"))?;
                self.memo_put(i)?;
            }
            b'h' => {
                let i = self.u8()?;
                self.memo_get(u32::from(i))?;
            }
            b'j' => {
                let i = u32::from_le_bytes(self.array()?);
                self.memo_get(i)?;
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// Globals, `REDUCE` and `BUILD`. Whether `opcode` is one of them.
    fn object_op(&mut self, opcode: u8) -> Result<bool, PickleError> {
        match opcode {
            b'c' => {
                let module = self.line()?;
                let name = self.line()?;
                self.global(module, name)?;
            }
            0x93 => {
                let name = self.pop_value("a global name")?;
                let module = self.pop_value("a global module")?;
                match (module, name) {
                    (Value::Str(module), Value::Str(name)) => self.global(module, name)?,
                    _ => return Err(self.err("STACK_GLOBAL needs two strings")),
                }
            }
            b'R' => self.reduce()?,
            b'b' => self.build()?,
            _ => return Ok(false),
        }
        Ok(true)
    }
    fn long(&self, bytes: &[u8]) -> Result<i64, PickleError> {
        if bytes.is_empty() {
            return Ok(0);
        }
        if bytes.len() > 8 {
            return Err(self.err("integer does not fit in 64 bits"));
        }
        let negative = bytes[bytes.len() - 1] & 0x80 != 0;
        let mut buffer = if negative { [0xff; 8] } else { [0; 8] };
        buffer[..bytes.len()].copy_from_slice(bytes);
        Ok(i64::from_le_bytes(buffer))
    }

    /// A tuple of finished values becomes a `Value::Tuple`; one holding numpy internals (a dtype,
    /// a global) stays an `Object::Tuple`, usable only as `REDUCE` arguments or `BUILD` state.
    fn push_tuple(&mut self, items: Vec<Object>) {
        if items.iter().all(|o| matches!(o, Object::Value(_))) {
            let values = items
                .into_iter()
                .filter_map(|o| match o {
                    Object::Value(v) => Some(v),
                    _ => None,
                })
                .collect();
            self.push_value(Value::Tuple(values));
        } else {
            self.push(Object::Tuple(items));
        }
    }

    fn global(&mut self, module: String, name: String) -> Result<(), PickleError> {
        match Global::resolve(&module, &name) {
            Some(g) => {
                self.push(Object::Global(g));
                Ok(())
            }
            None => Err(PickleError::UnknownGlobal {
                module,
                name,
                offset: self.op_offset,
            }),
        }
    }

    fn tuple_items(&self, object: Object, what: &str) -> Result<Vec<Object>, PickleError> {
        match object {
            Object::Tuple(items) => Ok(items),
            Object::Value(Value::Tuple(values)) => {
                Ok(values.into_iter().map(Object::Value).collect())
            }
            _ => Err(self.err(format!("{what} must be a tuple"))),
        }
    }

    fn reduce(&mut self) -> Result<(), PickleError> {
        let args = self.pop()?;
        let callable = self.pop()?;
        let Object::Global(global) = callable else {
            return Err(self.err("REDUCE on an object that is not a supported global"));
        };
        let mut args = self.tuple_items(args, "REDUCE arguments")?.into_iter();
        match global {
            Global::Reconstruct => match args.next() {
                Some(Object::Global(Global::NdArrayType)) => self.push(Object::EmptyArray),
                _ => {
                    return Err(
                        self.err("_reconstruct expects numpy.ndarray as its first argument")
                    );
                }
            },
            Global::DtypeConstructor => match args.next() {
                Some(Object::Value(Value::Str(text))) => {
                    let dtype = Dtype::parse(&text)?;
                    self.push(Object::Dtype(dtype));
                }
                _ => return Err(self.err("numpy.dtype expects a type string")),
            },
            Global::ScalarConstructor => match (args.next(), args.next()) {
                (Some(Object::Dtype(dtype)), Some(Object::Value(Value::Bytes(raw)))) => {
                    let scalar = NdArray::new(dtype, Vec::new(), false, raw)
                        .map_err(|e| self.err(format!("numpy scalar: {e}")))?;
                    self.push_value(Value::Scalar(scalar));
                }
                _ => return Err(self.err("numpy scalar expects (dtype, bytes)")),
            },
            Global::CodecsEncode => match (args.next(), args.next()) {
                (
                    Some(Object::Value(Value::Str(text))),
                    Some(Object::Value(Value::Str(encoding))),
                ) if encoding == "latin1" || encoding == "latin-1" => {
                    let bytes = latin1(&text)
                        .ok_or_else(|| self.err("_codecs.encode: character above U+00FF"))?;
                    self.push_value(Value::Bytes(bytes));
                }
                _ => return Err(self.err("_codecs.encode expects (str, 'latin1')")),
            },
            Global::Bytes => match args.next() {
                None => self.push_value(Value::Bytes(Vec::new())),
                Some(Object::Value(Value::Bytes(b))) => self.push_value(Value::Bytes(b)),
                _ => return Err(self.err("bytes() expects no argument or a bytes object")),
            },
            Global::FromBuffer => {
                let (buffer, dtype, shape, order) =
                    (args.next(), args.next(), args.next(), args.next());
                let (
                    Some(Object::Value(Value::Bytes(raw))),
                    Some(Object::Dtype(dtype)),
                    Some(Object::Value(shape)),
                    Some(Object::Value(Value::Str(order))),
                ) = (buffer, dtype, shape, order)
                else {
                    return Err(self.err("_frombuffer expects (bytes, dtype, shape, order)"));
                };
                let shape = shape_of(&shape).map_err(|m| self.err(format!("_frombuffer: {m}")))?;
                let fortran_order = match order.as_str() {
                    "C" => false,
                    "F" => true,
                    other => return Err(self.err(format!("_frombuffer: unknown order {other:?}"))),
                };
                let array = NdArray::new(dtype, shape, fortran_order, raw)
                    .map_err(|e| self.err(format!("_frombuffer: {e}")))?;
                self.push_value(Value::Array(array));
            }
            Global::NdArrayType => return Err(self.err("numpy.ndarray cannot be called directly")),
        }
        Ok(())
    }

    fn build(&mut self) -> Result<(), PickleError> {
        let state = self.pop()?;
        let offset = self.op_offset;
        let state = self.tuple_items(state, "BUILD state")?;
        let top = self.top_mut()?;
        match top {
            Object::EmptyArray => {
                let array = array_from_state(state)
                    .map_err(|m| malformed(offset, format!("numpy array state: {m}")))?;
                *top = Object::Value(Value::Array(array));
                Ok(())
            }
            Object::Dtype(dtype) => {
                match state.get(1) {
                    Some(Object::Value(Value::Str(order))) => match order.as_str() {
                        ">" => dtype.big_endian = dtype.size > 1,
                        "<" | "|" | "=" => dtype.big_endian = false,
                        other => {
                            return Err(malformed(
                                offset,
                                format!("unknown dtype byte order {other:?}"),
                            ));
                        }
                    },
                    _ => return Err(malformed(offset, "dtype state lacks a byte order")),
                }
                if !matches!(state.get(3), None | Some(Object::Value(Value::None))) {
                    return Err(PickleError::UnsupportedDtype(
                        "structured dtype".to_string(),
                    ));
                }
                Ok(())
            }
            _ => Err(malformed(
                offset,
                "BUILD on an object other than a numpy array or dtype",
            )),
        }
    }
}

fn latin1(text: &str) -> Option<Vec<u8>> {
    text.chars()
        .map(|c| u8::try_from(u32::from(c)).ok())
        .collect()
}

fn shape_of(value: &Value) -> Result<Vec<usize>, String> {
    let Value::Tuple(dims) = value else {
        return Err("shape is not a tuple of ints".to_string());
    };
    let shape = dims
        .iter()
        .map(|d| match d {
            Value::Int(i) => usize::try_from(*i).map_err(|_| format!("negative dimension {i}")),
            other => Err(format!("dimension is a {}", other.type_name())),
        })
        .collect::<Result<Vec<usize>, String>>()?;
    if element_count(&shape).is_none() {
        return Err(format!("shape {shape:?} overflows"));
    }
    Ok(shape)
}

fn array_from_state(state: Vec<Object>) -> Result<NdArray, String> {
    let mut items = state.into_iter();
    let count = items.len();
    if count == 5 {
        items.next();
    } else if count != 4 {
        return Err(format!("expected 4 or 5 items, got {count}"));
    }
    let shape = match items.next() {
        Some(Object::Value(shape)) => shape_of(&shape)?,
        _ => return Err("shape is not a tuple of ints".to_string()),
    };
    let dtype = match items.next() {
        Some(Object::Dtype(d)) => d,
        _ => return Err("missing dtype".to_string()),
    };
    let fortran_order = match items.next() {
        Some(Object::Value(Value::Bool(b))) => b,
        Some(Object::Value(Value::Int(i))) => i != 0,
        _ => return Err("fortran flag is not a bool".to_string()),
    };
    let raw = match items.next() {
        Some(Object::Value(Value::Bytes(b))) => b,
        Some(Object::Value(Value::Str(s))) => latin1(&s).ok_or("raw data string is not latin-1")?,
        Some(Object::Value(Value::List(_))) => {
            return Err("object arrays are not supported".to_string());
        }
        _ => return Err("raw data is not bytes".to_string()),
    };
    NdArray::new(dtype, shape, fortran_order, raw).map_err(|e| e.to_string())
}
