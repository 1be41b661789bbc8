#!/usr/bin/env python3
"""Writes the YCB-Video and LineMOD reader fixtures with the real tools' writers.

- tests/fixtures/ycb/meta_compressed.mat, meta_plain.mat: scipy.io.savemat (MAT v5) with the
  variables of YCB-Video's -meta.mat, plus a string, a cell and a struct the reader must skip;
- tests/fixtures/ycb/posecnn_000000.mat: a 48 x 48 PoseCNN results file (results_PoseCNN_RSS2018
  layout: uint8 `labels`, float32 `rois` [batch, class, x1, y1, x2, y2], `poses`);
- tests/fixtures/linemod/{gt,info,models_info}.yml: PyYAML in DenseFusion's layout
  (gt.yml block lists with flow sequences, models_info.yml flow mappings);
- tests/fixtures/linemod/obj_01.ply (ASCII with normals and colours), obj_02.ply (binary);
- expected.json next to them: the values the Rust tests check.

Usage: pip install numpy scipy pyyaml && python3 scripts/make_ycb_linemod_fixtures.py
"""
import json
import os
import struct

import numpy as np
import scipy.io
import yaml

ROOT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures")


def rotation(a, b):
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, cb, -sb], [0, sb, cb]])
    return rz @ rx


def ycb():
    out = os.path.join(ROOT, "ycb")
    os.makedirs(out, exist_ok=True)
    r1, r2 = rotation(0.3, -0.7), rotation(-1.2, 0.4)
    poses = np.zeros((3, 4, 2))
    poses[:, :3, 0], poses[:, 3, 0] = r1, [0.05, -0.02, 0.81]
    poses[:, :3, 1], poses[:, 3, 1] = r2, [-0.11, 0.07, 0.95]
    k = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]])
    meta = {
        "cls_indexes": np.array([[1], [5]], dtype=np.float64),
        "poses": poses,
        "factor_depth": np.array([[10000]], dtype=np.float64),
        "intrinsic_matrix": k,
        "center": np.array([[300.5, 200.25], [120.0, 330.0]]),
        "note": "a string the reader skips",
        "cells": np.array([[np.array([1.0]), "x"]], dtype=object),
        "info": {"a": np.array([1.0, 2.0])},
    }
    scipy.io.savemat(os.path.join(out, "meta_compressed.mat"), meta, do_compression=True)
    single = {
        "cls_indexes": np.array([[21]], dtype=np.uint8),
        "poses": poses[:, :, 1],
        "factor_depth": np.array([[10000]], dtype=np.int32),
    }
    scipy.io.savemat(os.path.join(out, "meta_plain.mat"), single, do_compression=False)
    # A class index no 8-bit label image can hold.
    beyond = dict(single, cls_indexes=np.array([[300]], dtype=np.float64))
    scipy.io.savemat(os.path.join(out, "meta_class300.mat"), beyond, do_compression=False)
    expected = {
        "compressed": {
            "classes": [1, 5],
            "rotation_1": r2.tolist(),
            "translation_1": [-0.11, 0.07, 0.95],
            "intrinsics": [1066.778, 1067.487, 312.9869, 241.3109],
            "center_10": 120.0,
        },
        "plain": {"classes": [21], "rotation_0": r2.tolist()},
    }
    with open(os.path.join(out, "expected.json"), "w") as f:
        json.dump(expected, f, indent=1)


def posecnn():
    out = os.path.join(ROOT, "ycb")
    labels = np.zeros((48, 48), dtype=np.uint8)
    labels[8:40, 8:40] = 1
    labels[0:4, 40:48] = 3
    rois = np.array([[0, 1, 8, 8, 40, 40], [0, 3, 40, 0, 48, 4]], dtype=np.float32)
    poses = np.zeros((2, 7), dtype=np.float32)
    poses[:, 0] = 1.0
    scipy.io.savemat(
        os.path.join(out, "posecnn_000000.mat"),
        {"labels": labels, "rois": rois, "poses": poses},
        do_compression=True,
    )


def linemod():
    out = os.path.join(ROOT, "linemod")
    os.makedirs(out, exist_ok=True)
    r = rotation(0.5, 1.1)
    gt = {
        0: [
            {
                "cam_R_m2c": [float(v) for v in r.reshape(-1)],
                "cam_t_m2c": [-105.3577515, -117.52119142, 1014.8770132],
                "obj_bb": [244, 150, 44, 58],
                "obj_id": 1,
            }
        ],
        1: [
            {"cam_R_m2c": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], "cam_t_m2c": [1.0, 2.0, 3.0], "obj_bb": [0, 0, 1, 1], "obj_id": 2},
            {"cam_R_m2c": [float(v) for v in r.T.reshape(-1)], "cam_t_m2c": [4.0, 5.0, 600.0], "obj_bb": [10, 20, 30, 40], "obj_id": 6},
        ],
    }
    info = {
        0: {"cam_K": [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0], "depth_scale": 1.0},
        1: {"cam_K": [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0], "depth_scale": 1.0},
    }
    models = {
        1: {"diameter": 102.09865663, "min_x": -37.9343, "min_y": -38.7996, "min_z": -45.8845,
            "size_x": 75.8686, "size_y": 77.5992, "size_z": 91.769},
        10: {"diameter": 164.62758, "min_x": -53.2, "min_y": -70.1, "min_z": -30.5,
             "size_x": 106.4, "size_y": 140.2, "size_z": 61.0},
    }
    # PyYAML's default dump (block style, 80 columns), as any tool writing these files would.
    with open(os.path.join(out, "gt.yml"), "w") as f:
        yaml.dump(gt, f)
    with open(os.path.join(out, "info.yml"), "w") as f:
        yaml.dump(info, f)
    with open(os.path.join(out, "models_info.yml"), "w") as f:
        for key, value in models.items():
            f.write(f"{key}: " + yaml.dump(value, default_flow_style=True, width=10000))
    points = [(-37.9343, 1.5, 20.0), (37.9343, -38.7996, 45.8845), (0.0, 38.7996, -45.8845)]
    with open(os.path.join(out, "obj_01.ply"), "w") as f:
        f.write("ply\nformat ascii 1.0\ncomment fixture\nelement vertex 3\nproperty float x\nproperty float y\n"
                "property float z\nproperty float nx\nproperty float ny\nproperty float nz\nproperty uchar red\n"
                "property uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
        for p in points:
            f.write(f"{p[0]} {p[1]} {p[2]} 0 0 1 10 20 30\n")
        f.write("3 0 1 2\n")
    with open(os.path.join(out, "obj_02.ply"), "wb") as f:
        f.write(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                b"property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\n"
                b"property list uchar int vertex_indices\nend_header\n")
        for p in points:
            f.write(struct.pack("<fffBBB", *p, 1, 2, 3))
        f.write(struct.pack("<Biii", 3, 0, 1, 2))
    with open(os.path.join(out, "expected.json"), "w") as f:
        json.dump({"rotation_0": r.tolist(), "points": points}, f, indent=1)


if __name__ == "__main__":
    ycb()
    posecnn()
    linemod()
