#!/usr/bin/env python3
"""Writes NOCS "final results" pickles with real numpy: the fixtures of `dualpose metrics`.

    pip install numpy
    python3 scripts/make_results_fixtures.py tests/fixtures/results

Deterministic (seed 2021). Each image has 2 to 6 GT objects of random classes with realistic
sizes and poses; predictions are the GTs perturbed by a few degrees and centimetres, some
symmetric objects spun about their axis, a few class confusions, misses and false positives, and
distinct random scores (so that no evaluator's tie rule matters). Images 0-9 are written one dict
per file at protocol 2 (as NOCS-era tools do); images 10 and 11 share one file, a list of two
dicts at protocol 4.
"""
import math
import os
import pickle
import sys

import numpy as np


def rotation(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def random_axis_rotation(rng, degrees):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = math.radians(degrees)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def pose(scale, r, t):
    m = np.eye(4)
    m[:3, :3] = scale * r
    m[:3, 3] = t
    m[3] = [0.0, 0.0, 0.0, 1.0]
    return m


def image(rng, index):
    n = int(rng.integers(2, 7))
    gt_ids, gt_rts, gt_scales, handles = [], [], [], []
    pred_ids, pred_rts, pred_scales, scores = [], [], [], []
    for _ in range(n):
        cls = int(rng.integers(1, 7))
        scale = rng.uniform(0.08, 0.35)
        extents = rng.uniform(0.3, 1.0, size=3)
        extents /= np.linalg.norm(extents)
        r = rotation("y", rng.uniform(-math.pi, math.pi)) @ rotation("x", rng.normal(0, 0.15))
        t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.6, 1.2)])
        gt_ids.append(cls)
        gt_rts.append(pose(scale, r, t))
        gt_scales.append(extents)
        handles.append(int(rng.random() < 0.7) if cls == 6 else 1)
        if rng.random() < 0.15:
            continue  # missed detection
        pr = random_axis_rotation(rng, abs(rng.normal(0, 6))) @ r
        if cls in (1, 2, 4) and rng.random() < 0.5:
            pr = pr @ rotation("y", rng.uniform(-math.pi, math.pi))
        pt = t + rng.normal(0, 0.015, size=3)
        ps = scale * rng.uniform(0.92, 1.08)
        pe = extents * rng.uniform(0.9, 1.1, size=3)
        pe /= np.linalg.norm(pe)
        pcls = cls if rng.random() > 0.05 else int(rng.integers(1, 7))
        pred_ids.append(pcls)
        pred_rts.append(pose(ps, pr, pt))
        pred_scales.append(pe)
        scores.append(rng.uniform(0.3, 1.0))
    for _ in range(int(rng.integers(0, 2))):
        e = rng.uniform(0.3, 1.0, size=3)
        pred_ids.append(int(rng.integers(1, 7)))
        pred_rts.append(pose(rng.uniform(0.1, 0.3), rotation("y", rng.uniform(-3, 3)), [rng.uniform(-0.4, 0.4), 0.1, rng.uniform(0.6, 1.2)]))
        pred_scales.append(e / np.linalg.norm(e))
        scores.append(rng.uniform(0.05, 0.6))
    m = len(pred_ids)
    return {
        "image_path": f"data/real/test/scene_{index // 4 + 1}/{index % 4:04d}",
        "gt_class_ids": np.array(gt_ids, dtype=np.int32),
        "gt_bboxes": np.zeros((n, 4), dtype=np.int32) + np.array([10, 10, 100, 100], dtype=np.int32),
        "gt_RTs": np.array(gt_rts),
        "gt_scales": np.array(gt_scales, dtype=np.float32),
        "gt_handle_visibility": np.array(handles, dtype=np.int64),
        "pred_class_ids": np.array(pred_ids, dtype=np.int32),
        "pred_bboxes": np.zeros((m, 4), dtype=np.int32) + np.array([12, 12, 98, 98], dtype=np.int32),
        "pred_scores": np.array(scores, dtype=np.float32),
        "pred_RTs": np.array(pred_rts).reshape(m, 4, 4),
        "pred_scales": np.array(pred_scales).reshape(m, 3),
    }


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    rng = np.random.default_rng(2021)
    images = [image(rng, i) for i in range(12)]
    for i in range(10):
        with open(os.path.join(out, f"results_{i:04d}.pkl"), "wb") as f:
            pickle.dump(images[i], f, protocol=2)
    with open(os.path.join(out, "results_0010_0011.pkl"), "wb") as f:
        pickle.dump(images[10:12], f, protocol=4)


if __name__ == "__main__":
    main()
