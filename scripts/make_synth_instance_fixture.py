#!/usr/bin/env python3
"""Decodes generated YCB-style and LineMOD-style frames with the real tools' readers.

Runs `dualpose synth --style ycb` and `--style linemod` (small datasets, fixed seeds) into a
temporary folder, reads them back with scipy.io.loadmat (-meta.mat) and PyYAML (gt.yml,
info.yml, models_info.yml) as DenseFusion's loaders do, and writes what they decoded to
tests/fixtures/synth/expected.json. The Rust test `crates/dualpose-synth/tests/instance_level.rs`
generates the same datasets, reads them with the project's readers and must get these values.

Usage: pip install numpy scipy pyyaml
       python3 scripts/make_synth_instance_fixture.py [path/to/dualpose]
"""
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import scipy.io
import yaml

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
OUT = os.path.join(ROOT, "tests", "fixtures", "synth", "expected.json")
# Keep in step with the Rust test.
YCB_ARGS = ["--style", "ycb", "--images", "4", "--views-per-scene", "2", "--seed", "7"]
LINEMOD_ARGS = ["--style", "linemod", "--images", "10", "--seed", "7"]


def synth(binary, args, out):
    subprocess.run([binary, "synth", "--out", out, "--threads", "2"] + args, check=True)


def ycb(root):
    frames = {}
    for list_name in ["train.txt", "keyframe.txt"]:
        with open(os.path.join(root, "image_sets", list_name)) as f:
            entries = [l.strip() for l in f if l.strip()]
        for entry in entries:
            meta = scipy.io.loadmat(os.path.join(root, "data", entry + "-meta.mat"))
            poses = meta["poses"]
            if poses.ndim == 2:
                poses = poses[:, :, None]
            frames[entry] = {
                "cls_indexes": meta["cls_indexes"].flatten().astype(int).tolist(),
                "poses": [poses[:, :, k].tolist() for k in range(poses.shape[2])],
                "factor_depth": float(meta["factor_depth"].flatten()[0]),
                "intrinsic_matrix": meta["intrinsic_matrix"].tolist(),
            }
    with open(os.path.join(root, "image_sets", "classes.txt")) as f:
        classes = [l.strip() for l in f if l.strip()]
    return {"frames": frames, "classes": classes}


def linemod(root):
    objects = {}
    with open(os.path.join(root, "models", "models_info.yml")) as f:
        info = yaml.safe_load(f)
    for obj in sorted(info):
        folder = os.path.join(root, "data", "%02d" % obj)
        with open(os.path.join(folder, "gt.yml")) as f:
            gt = yaml.safe_load(f)
        with open(os.path.join(folder, "info.yml")) as f:
            cam = yaml.safe_load(f)
        lists = {}
        for split in ["train", "test"]:
            with open(os.path.join(folder, split + ".txt")) as f:
                lists[split] = [int(l) for l in f if l.strip()]
        objects[str(obj)] = {
            "diameter": info[obj]["diameter"],
            "gt": {str(k): v for k, v in gt.items()},
            "cam_K": {str(k): v["cam_K"] for k, v in cam.items()},
            "lists": lists,
        }
    return objects


def main():
    binary = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
        os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target")), "release", "dualpose")
    with tempfile.TemporaryDirectory() as tmp:
        synth(binary, YCB_ARGS, os.path.join(tmp, "ycb"))
        synth(binary, LINEMOD_ARGS, os.path.join(tmp, "linemod"))
        expected = {
            "ycb": ycb(os.path.join(tmp, "ycb")),
            "linemod": linemod(os.path.join(tmp, "linemod")),
        }
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump(expected, f, indent=1, sort_keys=True)
        f.write("\n")
    print("wrote", OUT)


if __name__ == "__main__":
    main()
