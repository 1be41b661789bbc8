#!/usr/bin/env python3
"""Writes pickles with real numpy, the reference files for the dualpose-pickle reader.

    pip install numpy
    python3 scripts/make_numpy_pickle_fixtures.py tests/fixtures/pickle

For each protocol 2, 3, 4 and 5 it writes `numpy_p<k>.pkl` holding a NOCS-style "final results"
dict plus dtype and memory-order corner cases, and `expected.json` describing every entry (dtype
string, shape, Fortran flag and the C-order values), which the Rust tests compare against.

With `--check DIR` it instead loads every `*.pkl` in DIR (files written by the Rust writer) and
prints their keys, dtypes and shapes, to confirm numpy reads them.
"""
import json
import pickle
import sys

import numpy as np


def payload():
    rt = np.eye(4, dtype=np.float32)[None].repeat(2, axis=0)
    rt[1, :3, 3] = [0.1, -0.2, 0.9]
    return {
        "image_path": "data/real/test/scene_1/0000",
        "image_id": np.int64(7),
        "gt_class_ids": np.array([1, 6], dtype=np.int32),
        "gt_bboxes": np.array([[10, 20, 110, 220], [5, 6, 7, 8]], dtype=np.int32),
        "gt_RTs": rt,
        "gt_scales": np.array([[0.5, 0.7, 0.5], [0.6, 0.6, 0.52]], dtype=np.float32),
        "gt_handle_visibility": np.array([1, 0], dtype=np.int64),
        "pred_scores": np.array([0.9, 0.25], dtype=np.float64),
        "pred_masks": np.array([[True, False, True], [False, False, True]]),
        "fortran_f8": np.asfortranarray(np.arange(6, dtype=np.float64).reshape(2, 3)),
        "big_endian_i4": np.arange(4, dtype=">i4"),
        "uint8": np.array([0, 200, 255], dtype=np.uint8),
        "int16": np.array([-3, 300], dtype=np.int16),
        "empty": np.zeros((0, 4, 4), dtype=np.float32),
        "score": np.float32(0.75),
        "flag": np.bool_(True),
        "nested": [1, 2.5, "three", (4, None), {"k": b"bytes"}, True, -70000, 2**40],
        "same_dtype_twice": [np.zeros(2, dtype=np.float32), np.ones(2, dtype=np.float32)],
    }


def describe(value):
    if isinstance(value, np.ndarray) or isinstance(value, np.generic):
        array = np.asarray(value)
        return {
            "dtype": array.dtype.str,
            "shape": list(array.shape),
            "fortran": bool(array.flags.f_contiguous and not array.flags.c_contiguous),
            "values": [float(v) for v in array.reshape(-1, order="C")],
        }
    return None


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "--check":
        import glob
        import os

        for path in sorted(glob.glob(os.path.join(sys.argv[2], "*.pkl"))):
            with open(path, "rb") as f:
                data = pickle.load(f)
            items = data.items() if isinstance(data, dict) else enumerate(data)
            for key, value in items:
                d = describe(value)
                print(path, key, d if d is None else (d["dtype"], d["shape"], d["values"][:4]), "" if d else repr(value)[:60])
        return
    out = sys.argv[1]
    data = payload()
    for protocol in (2, 3, 4, 5):
        with open(f"{out}/numpy_p{protocol}.pkl", "wb") as f:
            pickle.dump(data, f, protocol=protocol)
    expected = {"numpy_version": np.__version__, "arrays": {}}
    for key, value in data.items():
        d = describe(value)
        if d is not None:
            expected["arrays"][key] = d
    with open(f"{out}/expected.json", "w") as f:
        json.dump(expected, f, indent=1, sort_keys=True)


if __name__ == "__main__":
    main()
