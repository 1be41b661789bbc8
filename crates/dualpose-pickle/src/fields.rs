//! Typed access to the fields of a pickled dict, with error messages that name the key.
//!
//! Numeric fields may be numpy arrays or scalars, or Python lists and tuples of numbers, as the
//! different writers of the NOCS tool chains produce them.

use crate::Value;

/// The value of `key`, or an error naming the missing key.
pub fn required<'a>(dict: &'a Value, key: &str) -> Result<&'a Value, String> {
    dict.get(key).ok_or_else(|| format!("missing key `{key}`"))
}

/// A numeric array, scalar or list of numbers as f64 in C order, with its shape.
pub fn numbers(value: &Value, key: &str) -> Result<(Vec<f64>, Vec<usize>), String> {
    match value {
        Value::Array(a) | Value::Scalar(a) => Ok((
            a.to_f64().map_err(|e| format!("`{key}`: {e}"))?,
            a.shape.clone(),
        )),
        Value::Int(_) | Value::Float(_) | Value::Bool(_) => {
            let x = value.as_f64().unwrap_or(f64::NAN);
            Ok((vec![x], Vec::new()))
        }
        Value::List(items) | Value::Tuple(items) => {
            let mut flat = Vec::with_capacity(items.len());
            let mut inner: Option<Vec<usize>> = None;
            for item in items {
                let (v, shape) = match item {
                    Value::Int(_) | Value::Float(_) | Value::Bool(_) => {
                        (vec![item.as_f64().unwrap_or(f64::NAN)], Vec::new())
                    }
                    Value::Array(_) | Value::Scalar(_) | Value::List(_) | Value::Tuple(_) => {
                        numbers(item, key)?
                    }
                    other => {
                        return Err(format!(
                            "`{key}` holds a {}, expected numbers",
                            other.type_name()
                        ));
                    }
                };
                match &inner {
                    None => inner = Some(shape),
                    Some(s) if *s == shape => {}
                    Some(s) => {
                        return Err(format!(
                            "`{key}` mixes elements of shapes {s:?} and {shape:?}"
                        ));
                    }
                }
                flat.extend(v);
            }
            let mut shape = vec![items.len()];
            shape.extend(inner.unwrap_or_default());
            Ok((flat, shape))
        }
        other => Err(format!(
            "`{key}` is a {}, expected an array",
            other.type_name()
        )),
    }
}

/// Rows of a `(n, width)` array (an empty array of any shape is zero rows; a flat array of
/// `width` values is one row when `width > 1`, and a flat array is `n` rows when `width == 1`).
pub fn rows(value: &Value, key: &str, width: usize) -> Result<Vec<Vec<f64>>, String> {
    let (v, shape) = numbers(value, key)?;
    if v.is_empty() {
        return Ok(Vec::new());
    }
    let ok = match shape.as_slice() {
        [_, w] => *w == width,
        [w] => width == 1 || *w == width,
        _ => false,
    };
    if !ok {
        return Err(format!(
            "`{key}` has shape {shape:?}, expected (n, {width})"
        ));
    }
    Ok(v.chunks(width).map(<[f64]>::to_vec).collect())
}

/// `(n, r, c)` matrices as row-major `r * c` vectors (an empty array is no matrix).
pub fn matrices(value: &Value, key: &str, r: usize, c: usize) -> Result<Vec<Vec<f64>>, String> {
    let (v, shape) = numbers(value, key)?;
    if v.is_empty() {
        return Ok(Vec::new());
    }
    if shape.len() != 3 || shape[1] != r || shape[2] != c {
        return Err(format!(
            "`{key}` has shape {shape:?}, expected (n, {r}, {c})"
        ));
    }
    Ok(v.chunks(r * c).map(<[f64]>::to_vec).collect())
}

/// Integers (numbers with no fractional part) of an array or list.
pub fn integers(value: &Value, key: &str) -> Result<Vec<i64>, String> {
    let (v, _) = numbers(value, key)?;
    v.into_iter()
        .map(|x| {
            if x.fract() == 0.0 && x.is_finite() {
                Ok(x as i64)
            } else {
                Err(format!("`{key}` holds the non-integer {x}"))
            }
        })
        .collect()
}

/// A list or tuple of strings (bytes are decoded as UTF-8, lossily).
pub fn strings(value: &Value, key: &str) -> Result<Vec<String>, String> {
    let items = value.as_sequence().ok_or_else(|| {
        format!(
            "`{key}` is a {}, expected a list of strings",
            value.type_name()
        )
    })?;
    items
        .iter()
        .map(|item| match item {
            Value::Str(s) => Ok(s.clone()),
            Value::Bytes(b) => Ok(String::from_utf8_lossy(b).into_owned()),
            other => Err(format!(
                "`{key}` holds a {}, expected strings",
                other.type_name()
            )),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::NdArray;

    #[test]
    fn nested_lists_keep_their_shape() {
        let m = Value::List(vec![
            Value::List(vec![Value::Int(1), Value::Float(2.5)]),
            Value::List(vec![Value::Int(3), Value::Int(4)]),
        ]);
        assert_eq!(
            numbers(&m, "m").unwrap(),
            (vec![1.0, 2.5, 3.0, 4.0], vec![2, 2])
        );
        let ragged = Value::List(vec![
            Value::List(vec![Value::Int(1)]),
            Value::List(vec![Value::Int(3), Value::Int(4)]),
        ]);
        assert!(numbers(&ragged, "m").unwrap_err().contains("mixes"));
    }

    #[test]
    fn matrices_check_the_shape() {
        let a = Value::Array(NdArray::from_f32(vec![2, 3, 3], &[0.0; 18]));
        assert_eq!(matrices(&a, "r", 3, 3).unwrap().len(), 2);
        let err = matrices(&a, "r", 4, 4).unwrap_err();
        assert!(err.contains("`r`") && err.contains("(n, 4, 4)"), "{err}");
        assert!(integers(&Value::List(vec![Value::Float(1.5)]), "k").is_err());
        assert_eq!(
            strings(&Value::List(vec![Value::Str("a".into())]), "s").unwrap(),
            vec!["a"]
        );
    }
}
