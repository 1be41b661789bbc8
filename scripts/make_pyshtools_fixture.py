#!/usr/bin/env python3
"""Generate tests/fixtures/pyshtools_dh.json, the pyshtools reference for the SHT tests.

Reproduce with:
    pip install pyshtools==4.14.1 numpy
    python3 scripts/make_pyshtools_fixture.py

For random, non-band-limited n x n grids it records the real orthonormal coefficients from
`pyshtools.expand.SHExpandDH(grid, norm=4, sampling=1, csphase=1)` (analysis), and for random
coefficients the grid from `pyshtools.expand.MakeGridDH(cilm, norm=4, sampling=1, csphase=1)`
(synthesis). pyshtools grids are [lat, lon]; the fixture stores grids in dualpose's
[lon, colat] layout (the transpose), flattened row-major, and coefficients in dualpose's flat
order k = l^2 + l + m (m > 0: cos, m < 0: sin).
"""
import json
import pathlib

import numpy as np
import pyshtools


def cilm_to_flat(cilm):
    lmax = cilm.shape[1]
    flat = np.zeros(lmax * lmax)
    for l in range(lmax):
        for m in range(-l, l + 1):
            k = l * l + l + m
            flat[k] = cilm[0, l, m] if m >= 0 else cilm[1, l, -m]
    return flat


def flat_to_cilm(flat, lmax):
    cilm = np.zeros((2, lmax, lmax))
    for l in range(lmax):
        for m in range(-l, l + 1):
            k = l * l + l + m
            if m >= 0:
                cilm[0, l, m] = flat[k]
            else:
                cilm[1, l, -m] = flat[k]
    return cilm


def main():
    rng = np.random.default_rng(20211011)
    cases = []
    for n, count in [(8, 2), (16, 2), (64, 1)]:
        for _ in range(count):
            grid_lat_lon = rng.standard_normal((n, n))
            cilm = pyshtools.expand.SHExpandDH(grid_lat_lon, norm=4, sampling=1, csphase=1)
            cases.append({
                "kind": "analysis",
                "n": n,
                "grid_lon_colat": grid_lat_lon.T.ravel().tolist(),
                "coefficients": cilm_to_flat(cilm[:, : n // 2, : n // 2]).tolist(),
            })
    for n in [8, 16]:
        lmax = n // 2
        flat = rng.standard_normal(lmax * lmax)
        grid_lat_lon = pyshtools.expand.MakeGridDH(
            flat_to_cilm(flat, lmax), norm=4, sampling=1, csphase=1, lmax=n // 2 - 1
        )
        assert grid_lat_lon.shape == (n, n), grid_lat_lon.shape
        cases.append({
            "kind": "synthesis",
            "n": n,
            "grid_lon_colat": grid_lat_lon.T.ravel().tolist(),
            "coefficients": flat.tolist(),
        })
    out = pathlib.Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "pyshtools_dh.json"
    out.write_text(json.dumps({"pyshtools": pyshtools.__version__, "cases": cases}))
    print(f"wrote {out} ({len(cases)} cases)")


if __name__ == "__main__":
    main()
