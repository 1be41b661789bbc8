//! Python objects and the pickle library's [`Value`]s, both ways: numpy arrays and scalars keep
//! their exact dtype, shape and memory order, so reading a pickle in Rust and handing it to
//! Python gives what `pickle.load` gives, and the reverse.

use dualpose_eval::results::FrameResult;
use dualpose_pickle::{Dtype, NdArray, Value};
use pyo3::IntoPyObjectExt;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use crate::errors;

/// A [`Value`] as the Python object `pickle.load` would give.
pub fn to_python<'py>(py: Python<'py>, value: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match value {
        Value::None => py.None().into_bound(py),
        Value::Bool(b) => (*b).into_bound_py_any(py)?,
        Value::Int(i) => (*i).into_bound_py_any(py)?,
        Value::Float(f) => (*f).into_bound_py_any(py)?,
        Value::Str(s) => s.as_str().into_bound_py_any(py)?,
        Value::Bytes(b) => PyBytes::new(py, b).into_any(),
        Value::List(items) => PyList::new(py, python_items(py, items)?)?.into_any(),
        Value::Tuple(items) => PyTuple::new(py, python_items(py, items)?)?.into_any(),
        Value::Dict(pairs) => {
            let dict = PyDict::new(py);
            for (k, v) in pairs {
                dict.set_item(to_python(py, k)?, to_python(py, v)?)?;
            }
            dict.into_any()
        }
        Value::Array(array) => numpy_array(py, array)?,
        Value::Scalar(array) => flat_array(py, array)?.get_item(0)?,
    })
}

fn python_items<'py>(py: Python<'py>, items: &[Value]) -> PyResult<Vec<Bound<'py, PyAny>>> {
    items.iter().map(|v| to_python(py, v)).collect()
}

/// The array's elements as a read-only one-dimensional numpy array of its dtype.
fn flat_array<'py>(py: Python<'py>, array: &NdArray) -> PyResult<Bound<'py, PyAny>> {
    let dtype = format!(
        "{}{}",
        array.dtype.byte_order_char(),
        array.dtype.type_str()
    );
    py.import("numpy")?
        .call_method1("frombuffer", (PyBytes::new(py, &array.data), dtype))
}

/// A writable numpy array with the array's dtype, shape and order.
fn numpy_array<'py>(py: Python<'py>, array: &NdArray) -> PyResult<Bound<'py, PyAny>> {
    let order = if array.fortran_order { "F" } else { "C" };
    let kwargs = PyDict::new(py);
    kwargs.set_item("order", order)?;
    let shaped =
        flat_array(py, array)?.call_method("reshape", (array.shape.clone(),), Some(&kwargs))?;
    shaped.call_method1("copy", ("K",))
}

/// A Python object as a [`Value`]; `path` names it in errors (`frames[2]['pred_RTs']`).
pub fn from_python(object: &Bound<'_, PyAny>, path: &str) -> PyResult<Value> {
    if object.is_none() {
        return Ok(Value::None);
    }
    if let Ok(b) = object.cast::<PyBool>() {
        return Ok(Value::Bool(b.is_true()));
    }
    if object.is_instance_of::<PyInt>() {
        let i: i64 = object
            .extract()
            .map_err(|_| errors::value(format!("{path}: the integer does not fit in 64 bits")))?;
        return Ok(Value::Int(i));
    }
    if object.is_instance_of::<PyFloat>() {
        return Ok(Value::Float(object.extract()?));
    }
    if let Ok(s) = object.cast::<PyString>() {
        return Ok(Value::Str(s.to_str()?.to_string()));
    }
    if let Ok(b) = object.cast::<PyBytes>() {
        return Ok(Value::Bytes(b.as_bytes().to_vec()));
    }
    if let Ok(list) = object.cast::<PyList>() {
        return sequence(list.iter(), path).map(Value::List);
    }
    if let Ok(tuple) = object.cast::<PyTuple>() {
        return sequence(tuple.iter(), path).map(Value::Tuple);
    }
    if let Ok(dict) = object.cast::<PyDict>() {
        let mut pairs = Vec::with_capacity(dict.len());
        for (k, v) in dict.iter() {
            let key = from_python(&k, path)?;
            let name = format!("{path}[{}]", k.repr()?);
            pairs.push((key, from_python(&v, &name)?));
        }
        return Ok(Value::Dict(pairs));
    }
    numpy_value(object, path)
}

fn sequence<'py>(
    items: impl Iterator<Item = Bound<'py, PyAny>>,
    path: &str,
) -> PyResult<Vec<Value>> {
    items
        .enumerate()
        .map(|(i, item)| from_python(&item, &format!("{path}[{i}]")))
        .collect()
}

/// A numpy array or scalar as a [`Value`], refusing anything else with its type named.
fn numpy_value(object: &Bound<'_, PyAny>, path: &str) -> PyResult<Value> {
    let numpy = object.py().import("numpy")?;
    let is_array = object.is_instance(&numpy.getattr("ndarray")?)?;
    let is_scalar = object.is_instance(&numpy.getattr("generic")?)?;
    if !is_array && !is_scalar {
        let type_name = object.get_type().name()?;
        return Err(errors::value(format!(
            "{path}: cannot store a {type_name} (None, bool, int, float, str, bytes, list, tuple, dict and numpy numeric arrays and scalars can be)"
        )));
    }
    let array = numpy.call_method1("asarray", (object,))?;
    let type_str: String = array.getattr("dtype")?.getattr("str")?.extract()?;
    let dtype = Dtype::parse(&type_str)
        .map_err(|e| errors::value(format!("{path}: numpy dtype {type_str}: {e}")))?;
    let shape: Vec<usize> = array.getattr("shape")?.extract()?;
    let flags = array.getattr("flags")?;
    let fortran = shape.len() > 1
        && flags.getattr("f_contiguous")?.extract::<bool>()?
        && !flags.getattr("c_contiguous")?.extract::<bool>()?;
    let bytes = array.call_method1("tobytes", (if fortran { "F" } else { "C" },))?;
    let data = bytes.cast::<PyBytes>()?.as_bytes().to_vec();
    let nd = NdArray::new(dtype, shape, fortran, data)
        .map_err(|e| errors::value(format!("{path}: {e}")))?;
    Ok(if is_scalar {
        Value::Scalar(nd)
    } else {
        Value::Array(nd)
    })
}

/// A list of Python result frames (dicts with a results pickle's keys) read as the evaluator
/// reads a results pickle; errors name the frame (`frames[2]`) and the key.
pub fn result_frames(frames: &Bound<'_, PyList>) -> PyResult<Vec<FrameResult>> {
    frames
        .iter()
        .enumerate()
        .map(|(i, frame)| {
            let name = format!("frames[{i}]");
            let value = from_python(&frame, &name)?;
            FrameResult::from_value(&value).map_err(|m| errors::value(format!("{name}: {m}")))
        })
        .collect()
}
