"""Spherical binning fixture: official float32 cell indices of points near bin edges.

Writes tests/fixtures/spherical/binning_f32.json. The indices are computed the way the official
`pc2sphericalmap` computes them (numpy float32: r, arccos(z / r) / t, arctan2, np.around), for
points placed within a few float32 ulps of the row and column edges, where a float64 binning
rounds the other way. Points in the two documented project differences (the south cap, y = 0)
are left out.

arccos and arctan2 are taken correctly rounded (evaluated in float64 on the float32 argument,
then rounded to float32): NumPy's own float32 versions are SIMD code that depends on the CPU
(SVML on AVX-512 machines) and can be 1 ulp away, which moves a point lying exactly on an edge;
the script counts those points. Usage: python3 scripts/make_binning_fixture.py [OUT]
"""

import json
import sys

import numpy as np


def rounded(f, *args):
    """A float32 function, correctly rounded: f in float64, rounded to float32."""
    return f(*(a.astype(np.float64) for a in args)).astype(np.float32)


def official_cells(pc, resolution, arccos, arctan2):
    """(a, b) per point, as the official code computes them (before its mod on the row)."""
    pc = pc.astype(np.float32)
    x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
    t = np.pi / resolution
    k = 2 * np.pi / resolution
    r = np.sqrt(np.sum(pc ** 2, axis=1) + 1e-10).astype(np.float32)
    row = np.around(arccos(z / r) / t).astype(np.int64)
    arr = arctan2(y, x)
    col = np.zeros(len(pc), dtype=np.float64)
    col[y > 0] = np.around(arr[y > 0] / k)
    col[y < 0] = np.around((arr[y < 0] + 2 * np.pi) / k)
    col = col.astype(np.int64) % resolution
    return col, row, r


def float64_cells(pc, resolution):
    """The same formulas in float64 (the binning this fixture guards against)."""
    pc = pc.astype(np.float32).astype(np.float64)
    x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
    r = np.sqrt(np.sum(pc ** 2, axis=1) + 1e-10)
    row = np.around(np.arccos(z / r) / (np.pi / resolution)).astype(np.int64)
    phi = np.arctan2(y, x)
    phi = np.where(phi < 0, phi + 2 * np.pi, phi)
    col = np.around(phi / (2 * np.pi / resolution)).astype(np.int64) % resolution
    return col, row


def edge_points(resolution, rng, count):
    """Points whose colatitude or longitude sits on a bin edge, nudged by a few ulps."""
    points = []
    for _ in range(count):
        radius = rng.uniform(0.02, 0.4)
        theta = (rng.integers(1, resolution - 1) + 0.5) * np.pi / resolution
        phi = (rng.integers(0, resolution) + 0.5) * 2 * np.pi / resolution
        # Either coordinate exactly on its edge, the other random.
        if rng.random() < 0.5:
            phi = rng.uniform(0, 2 * np.pi)
        else:
            theta = rng.uniform(0.2, np.pi - 0.2)
        p = radius * np.array(
            [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]
        )
        p = p.astype(np.float32)
        for _ in range(rng.integers(0, 4)):
            axis = rng.integers(0, 3)
            p[axis] = np.nextafter(p[axis], np.float32(rng.choice([-1.0, 1.0])))
        points.append(p)
    return np.array(points, dtype=np.float32)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures/spherical/binning_f32.json"
    rng = np.random.default_rng(13)
    cases = []
    for resolution in (64, 32):
        pc = edge_points(resolution, rng, 600)
        col, row, r = official_cells(
            pc,
            resolution,
            lambda q: rounded(np.arccos, q),
            lambda y, x: rounded(np.arctan2, y, x),
        )
        assert col.dtype == np.int64 and r.dtype == np.float32
        simd_col, simd_row, _ = official_cells(pc, resolution, np.arccos, np.arctan2)
        col64, row64 = float64_cells(pc, resolution)
        keep = (row < resolution) & (pc[:, 1] != 0)
        differs = keep & ((col != col64) | (row != row64))
        same = keep & ~differs
        # Every point where float32 and float64 disagree, and as many ordinary ones.
        chosen = np.concatenate(
            [np.flatnonzero(differs), np.flatnonzero(same)[: max(50, differs.sum())]]
        )
        cases.append(
            {
                "n": resolution,
                "points": [[float(v) for v in pc[i]] for i in chosen],
                "cells": [[int(col[i]), int(row[i])] for i in chosen],
                "r": [float(r[i]) for i in chosen],
                "float64_differs": int(differs.sum()),
                "numpy_simd_differs": int(
                    (keep & ((simd_col != col) | (simd_row != row)))[chosen].sum()
                ),
            }
        )
        print(
            f"n = {resolution}: {len(chosen)} points, {differs.sum()} where float64 differs, "
            f"{cases[-1]['numpy_simd_differs']} where this machine's numpy float32 SIMD differs"
        )
    with open(out, "w") as f:
        json.dump({"numpy": np.__version__, "cases": cases}, f)
        f.write("\n")


if __name__ == "__main__":
    main()
