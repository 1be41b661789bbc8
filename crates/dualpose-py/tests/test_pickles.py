"""Pickles: numpy-exact both ways, result and detection files checked as the readers check them."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import dualpose


def _sample():
    return {
        "floats": np.arange(12, dtype=np.float32).reshape(3, 4),
        "fortran": np.asfortranarray(np.arange(6, dtype=np.float64).reshape(2, 3)),
        "big_endian": np.arange(4, dtype=">f8"),
        "ints": np.array([-1, 2, 3], dtype=np.int64),
        "bytes_": np.array([0, 255], dtype=np.uint8),
        "mask": np.array([[True, False], [False, True]]),
        "scalar": np.float32(1.5),
        "empty": np.zeros((0, 4, 4)),
        "nested": [1, 2.5, "text", None, True, (3, b"raw")],
        "dict": {"a": {"b": [np.int32(7)]}},
    }


def _assert_equal(a, b, byte_order=True):
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray)
        if byte_order:
            assert a.dtype == b.dtype, (a.dtype, b.dtype)
        else:
            assert a.dtype.newbyteorder("=") == b.dtype.newbyteorder("="), (a.dtype, b.dtype)
        assert a.shape == b.shape
        assert a.flags.f_contiguous == b.flags.f_contiguous
        np.testing.assert_array_equal(a, b)
    elif isinstance(a, np.generic):
        assert type(a) is type(b) and a == b
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_equal(a[k], b[k], byte_order)
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b)
        for x, y in zip(a, b):
            _assert_equal(x, y, byte_order)
    else:
        assert type(a) is type(b) and a == b


@pytest.mark.parametrize("protocol", [2, 3])
def test_pickles_round_trip_and_load_in_plain_pickle(tmp_path, protocol):
    sample = _sample()
    path = tmp_path / "sample.pkl"
    dualpose.write_pickle(path, sample, protocol=protocol)
    with open(path, "rb") as f:
        # numpy loads the big-endian array as a native-order one of the same values.
        _assert_equal(sample, pickle.load(f), byte_order=False)
    _assert_equal(sample, dualpose.read_pickle(path))


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_pickles_python_writes_read_exactly(tmp_path, protocol):
    sample = _sample()
    with open(tmp_path / "by_python.pkl", "wb") as f:
        pickle.dump(sample, f, protocol=protocol)
    _assert_equal(sample, dualpose.read_pickle(tmp_path / "by_python.pkl"))


def test_what_a_pickle_cannot_hold_is_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match=r"object\['x'\]\[1\]: cannot store a set"):
        dualpose.write_pickle(tmp_path / "x.pkl", {"x": [1, {2}]})
    with pytest.raises(ValueError, match="f2"):
        dualpose.write_pickle(tmp_path / "x.pkl", np.zeros(2, dtype=np.float16))
    with pytest.raises(ValueError, match="protocol 4"):
        dualpose.write_pickle(tmp_path / "x.pkl", 1, protocol=4)
    assert not (tmp_path / "x.pkl").exists()
    with pytest.raises(FileNotFoundError, match="missing.pkl"):
        dualpose.read_pickle(tmp_path / "missing.pkl")
    (tmp_path / "code.pkl").write_bytes(pickle.dumps(pytest.raises, protocol=2))
    with pytest.raises(ValueError, match="unsupported global"):
        dualpose.read_pickle(tmp_path / "code.pkl")


def test_result_files_round_trip(tmp_path):
    frames = dualpose.generated_results(3, seed=1)
    one, many = tmp_path / "one.pkl", tmp_path / "many.pkl"
    dualpose.write_results(one, frames[0])
    dualpose.write_results(many, frames)
    with open(one, "rb") as f:
        plain = pickle.load(f)
    assert isinstance(plain, dict) and plain["pred_RTs"].shape[1:] == (4, 4)
    with open(many, "rb") as f:
        assert isinstance(pickle.load(f), list)
    back = dualpose.read_results(many)
    assert len(back) == 3
    for a, b in zip(frames, back):
        _assert_equal(a, b)
    bad = dict(frames[0])
    bad["pred_scores"] = bad["pred_scores"][:-1] if len(bad["pred_scores"]) else np.ones(3)
    with pytest.raises(ValueError, match=r"frames\[0\].*pred_scores"):
        dualpose.write_results(tmp_path / "bad.pkl", bad)
    assert not (tmp_path / "bad.pkl").exists()


def test_detection_files_round_trip(tmp_path):
    masks = np.zeros((4, 5, 2), dtype=bool)
    masks[1:3, 1:3, 0] = True
    masks[0, 4, 1] = True
    detections = {
        "pred_class_ids": np.array([1, 6], dtype=np.int32),
        "pred_scores": np.array([0.9, 0.4], dtype=np.float32),
        "pred_bboxes": np.array([[1, 1, 3, 3], [0, 4, 1, 5]], dtype=np.int32),
        "pred_masks": masks,
        "image_path": "data/real/test/scene_1/0000",
    }
    path = tmp_path / "results_test_scene_1_0000.pkl"
    dualpose.write_detections(path, detections)
    with open(path, "rb") as f:
        _assert_equal(detections, pickle.load(f))
    _assert_equal(detections, dualpose.read_detections(path))
    detections["pred_masks"] = masks[:, :, :1]
    with pytest.raises(ValueError, match="pred_masks"):
        dualpose.write_detections(tmp_path / "bad.pkl", detections)
