//! Reader against real numpy output, writer round trips, and robustness on arbitrary bytes.

use dualpose_pickle::{Dtype, ElementKind, NdArray, PickleError, Value, from_bytes, to_bytes};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn fixture(name: &str) -> Vec<u8> {
    let path = format!(
        "{}/../../tests/fixtures/pickle/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn dtype_str(d: &Dtype) -> String {
    format!("{}{}", d.byte_order_char(), d.type_str())
}

#[test]
fn reads_numpy_pickles_of_every_protocol() {
    let expected: serde_json::Value =
        serde_json::from_slice(&fixture("expected.json")).expect("expected.json");
    let arrays = expected["arrays"].as_object().expect("arrays");
    for protocol in 2..=5 {
        let value = from_bytes(&fixture(&format!("numpy_p{protocol}.pkl"))).expect("numpy pickle");
        for (key, spec) in arrays {
            let got = value
                .get(key)
                .and_then(Value::as_array)
                .unwrap_or_else(|| panic!("p{protocol}: {key}"));
            assert_eq!(
                dtype_str(&got.dtype),
                spec["dtype"].as_str().expect("dtype"),
                "p{protocol} {key} dtype"
            );
            let shape: Vec<usize> = spec["shape"]
                .as_array()
                .expect("shape")
                .iter()
                .map(|v| v.as_u64().expect("dim") as usize)
                .collect();
            assert_eq!(got.shape, shape, "p{protocol} {key} shape");
            let values: Vec<f64> = spec["values"]
                .as_array()
                .expect("values")
                .iter()
                .map(|v| v.as_f64().expect("value"))
                .collect();
            assert_eq!(
                got.to_f64().expect("numeric"),
                values,
                "p{protocol} {key} values"
            );
        }
        assert_eq!(
            value.get("image_path").and_then(Value::as_str),
            Some("data/real/test/scene_1/0000")
        );
        assert!(matches!(value.get("score"), Some(Value::Scalar(_))));
        assert_eq!(
            value
                .get("fortran_f8")
                .and_then(Value::as_array)
                .map(|a| a.fortran_order),
            Some(true)
        );
        assert!(
            value
                .get("big_endian_i4")
                .and_then(Value::as_array)
                .is_some_and(|a| a.dtype.big_endian)
        );
        assert_eq!(
            value
                .get("gt_class_ids")
                .and_then(Value::as_array)
                .map(|a| a.to_i64().expect("ints")),
            Some(vec![1, 6])
        );
        let masks = value
            .get("pred_masks")
            .and_then(Value::as_array)
            .expect("masks");
        assert_eq!(masks.dtype.kind, ElementKind::Bool);
        assert_eq!(
            masks.to_bool().expect("bools"),
            vec![true, false, true, false, false, true]
        );
        let nested = value
            .get("nested")
            .and_then(Value::as_sequence)
            .expect("nested list");
        assert_eq!(nested[0], Value::Int(1));
        assert_eq!(nested[1], Value::Float(2.5));
        assert_eq!(nested[2], Value::Str("three".into()));
        assert_eq!(nested[3], Value::Tuple(vec![Value::Int(4), Value::None]));
        assert_eq!(nested[4].get("k"), Some(&Value::Bytes(b"bytes".to_vec())));
        assert_eq!(nested[5], Value::Bool(true));
        assert_eq!(nested[6], Value::Int(-70000));
        assert_eq!(nested[7], Value::Int(1 << 40));
        // The second array of the same dtype refers to the memoised dtype: its type survives.
        let twice = value
            .get("same_dtype_twice")
            .and_then(Value::as_sequence)
            .expect("list");
        for a in twice {
            assert_eq!(
                a.as_array().map(|a| a.dtype),
                Some(Dtype::F4),
                "p{protocol}"
            );
        }
    }
}

fn random_value(rng: &mut ChaCha8Rng, depth: u32) -> Value {
    let leaf = depth == 0 || rng.random_bool(0.4);
    if leaf {
        match rng.random_range(0..10) {
            0 => Value::None,
            1 => Value::Bool(rng.random()),
            2 => Value::Int(rng.random_range(-300..300)),
            3 => Value::Int(rng.random()),
            4 => Value::Float(rng.random_range(-1e6..1e6)),
            5 => Value::Str(
                (0..rng.random_range(0..12))
                    .map(|_| rng.random_range('a'..='z'))
                    .collect::<String>()
                    + "é",
            ),
            6 => Value::Bytes(
                (0..rng.random_range(0..300))
                    .map(|_| rng.random())
                    .collect(),
            ),
            7 => {
                let n = rng.random_range(0..5);
                let values: Vec<f32> = (0..n * 3).map(|_| rng.random()).collect();
                Value::Array(NdArray::from_f32(vec![n, 3], &values))
            }
            8 => {
                let values: Vec<i64> = (0..4).map(|_| rng.random()).collect();
                let mut a = NdArray::from_i64(vec![2, 2], &values);
                a.fortran_order = rng.random();
                Value::Array(a)
            }
            _ => Value::scalar_f64(rng.random()),
        }
    } else {
        let n = rng.random_range(0..6);
        match rng.random_range(0..3) {
            0 => Value::List((0..n).map(|_| random_value(rng, depth - 1)).collect()),
            1 => Value::Tuple((0..n).map(|_| random_value(rng, depth - 1)).collect()),
            _ => Value::Dict(
                (0..n)
                    .map(|i| (Value::Str(format!("k{i}")), random_value(rng, depth - 1)))
                    .collect(),
            ),
        }
    }
}

#[test]
fn write_then_read_round_trips() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..400 {
        let value = random_value(&mut rng, 4);
        for protocol in [2, 3] {
            let bytes = to_bytes(&value, protocol).expect("writable");
            assert_eq!(
                from_bytes(&bytes).expect("readable"),
                value,
                "protocol {protocol}"
            );
        }
    }
    // Long lists cross the 1000-item batch boundary.
    let long = Value::List((0..2500).map(Value::Int).collect());
    assert_eq!(
        from_bytes(&to_bytes(&long, 3).expect("write")).expect("read"),
        long
    );
    assert!(to_bytes(&long, 4).is_err());

    // Files for `scripts/make_numpy_pickle_fixtures.py --check <dir>` (numpy reads the writer's output).
    let sample = Value::dict([
        (
            "gt_RTs",
            Value::Array(NdArray::from_f32(
                vec![1, 4, 4],
                &[
                    1.0, 0.0, 0.0, 0.1, 0.0, 1.0, 0.0, 0.2, 0.0, 0.0, 1.0, 0.9, 0.0, 0.0, 0.0, 1.0,
                ],
            )),
        ),
        (
            "pred_class_ids",
            Value::Array(NdArray::from_i64(vec![2], &[1, 6])),
        ),
        (
            "pred_masks",
            Value::Array(NdArray::from_bool(vec![2, 2], &[true, false, false, true])),
        ),
        (
            "image_path",
            Value::Str("data/real/test/scene_1/0000".into()),
        ),
        ("score", Value::scalar_f64(0.5)),
        ("empty", Value::Bytes(Vec::new())),
    ]);
    for protocol in [2, 3] {
        let path = format!(
            "{}/rust_written_p{protocol}.pkl",
            env!("CARGO_TARGET_TMPDIR")
        );
        std::fs::write(&path, to_bytes(&sample, protocol).expect("write")).expect("temporary file");
    }
}

#[test]
fn fortran_arrays_read_in_c_order() {
    // The logical array [[0, 1, 2], [3, 4, 5]] stored column by column.
    let mut a = NdArray::from_f64(vec![2, 3], &[0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
    a.fortran_order = true;
    assert_eq!(a.to_f64().expect("f64"), vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    let mut cube = NdArray::from_i32(vec![2, 2, 2], &[0, 4, 2, 6, 1, 5, 3, 7]);
    cube.fortran_order = true;
    assert_eq!(cube.to_i64().expect("i64"), (0..8).collect::<Vec<_>>());
}

#[test]
fn unknown_globals_are_named() {
    let bytes = b"\x80\x02cos\nsystem\nX\x02\x00\x00\x00ls\x85R.";
    match from_bytes(bytes) {
        Err(PickleError::UnknownGlobal { module, name, .. }) => {
            assert_eq!((module.as_str(), name.as_str()), ("os", "system"))
        }
        other => panic!("expected an unknown-global error, got {other:?}"),
    }
    let message = from_bytes(bytes).expect_err("error").to_string();
    assert!(message.contains("os.system"), "{message}");
}

#[test]
fn truncated_and_mutated_pickles_give_errors_not_panics() {
    let original = fixture("numpy_p3.pkl");
    for cut in 0..original.len() {
        assert!(
            from_bytes(&original[..cut]).is_err(),
            "a pickle cut at {cut} must not parse"
        );
    }
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    for _ in 0..3000 {
        let mut bytes = original.clone();
        for _ in 0..rng.random_range(1..6) {
            let i = rng.random_range(0..bytes.len());
            bytes[i] = rng.random();
        }
        let _ = from_bytes(&bytes);
    }
    for _ in 0..3000 {
        let n = rng.random_range(0..64);
        let mut bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
        if rng.random_bool(0.5) && !bytes.is_empty() {
            bytes[0] = 0x80;
        }
        let _ = from_bytes(&bytes);
    }
    // Huge declared lengths are rejected before allocating.
    assert!(matches!(
        from_bytes(b"\x80\x04\x8e\xff\xff\xff\xff\xff\xff\xff\x7f"),
        Err(PickleError::Truncated { .. })
    ));
}
