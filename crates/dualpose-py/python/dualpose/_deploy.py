"""Deployment with an exported graph: the ONNX export, and what a runtime computes around the
graph as ``dualpose infer`` does (``docs/deployment.md``)."""

from __future__ import annotations

import os
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from . import _native
from ._arrays import check_shape, color_image, depth_map, instance_mask, intrinsics

Path = Union[str, os.PathLike]


def observed_points(
    color: Any,
    depth: Any,
    mask: Any,
    camera: Any,
    instance_id: int = 255,
    *,
    depth_scale: float = 1.0,
) -> Tuple[np.ndarray, np.ndarray]:
    """The pixels of mask value ``instance_id`` that have depth, as the networks see them:
    ``(points, colours)``, each ``(N, 3)`` float32; the points back-projected with ``camera``
    (``(fx, fy, cx, cy)`` or a 3x3 matrix) into the flipped camera frame ``(-x, -y, z)`` in
    metres, the colours ``(rgb - mean) / 255``. ``color``, ``depth``, ``mask`` and
    ``depth_scale`` are as in :meth:`Predictor.predict`."""
    if not 0 <= int(instance_id) <= 255:
        raise ValueError(f"instance_id: {instance_id} is not a mask value (0-255)")
    return _native.observed_points(
        color_image(color),
        depth_map(depth),
        instance_mask(mask),
        intrinsics(camera),
        int(instance_id),
        float(depth_scale),
    )


def spherical_maps(points: Any, colours: Any, grid: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """DualPoseNet's input maps of one pass: ``points`` ``(N, 3)`` (flipped frame, metres)
    centred by their mean and binned with their ``colours`` on a ``grid`` x ``grid``
    Driscoll-Healy grid, each cell keeping its farthest point. Returns ``(dis, rgb, centroid)``:
    ``dis`` ``(grid, grid, 1)`` and ``rgb`` ``(grid, grid, 3)`` float32 (add a batch axis for
    the exported graph), the centroid ``(3,)`` float64 that the predicted translation is
    relative to."""
    p = np.ascontiguousarray(points, dtype=np.float32)
    c = np.ascontiguousarray(colours, dtype=np.float32)
    check_shape(p, "points", (None, 3))
    check_shape(c, "colours", (p.shape[0], 3))
    if int(grid) < 4 or int(grid) % 2:
        raise ValueError(f"grid: {grid} is not an even size of at least 4")
    if p.shape[0] == 0:
        raise ValueError("points: no points to bin")
    dis, rgb, centroid = _native.spherical_maps(p, c, int(grid))
    return dis, rgb, np.asarray(centroid, dtype=np.float64)


def export_onnx(
    out: Path,
    checkpoint: Optional[Path] = None,
    *,
    untrained: Optional[str] = None,
    seed: int = 0,
    sample: Optional[Path] = None,
    sample_batch: int = 2,
    backend: Optional[str] = None,
) -> Dict[str, str]:
    """``dualpose export --format onnx``: the network of ``checkpoint`` (a run folder, a
    checkpoint folder or its ``model.bpk``; VI-Net's translation-and-size network is the run's
    ``ts`` folder), or with ``untrained="KIND:PRESET"`` a preset's initial weights drawn from
    ``seed``, written to ``out`` as an ONNX model. With ``sample``, also writes seeded inputs
    and this build's outputs on them there (safetensors, ``input/NAME`` and ``output/NAME``).
    Returns the metadata stored in the model (kind, preset, grid, class names, version, the
    checkpoint's checksum, ...)."""
    spec = None
    if untrained is not None:
        kind, sep, preset = str(untrained).partition(":")
        if not sep:
            raise ValueError(f"untrained: {untrained!r} is not KIND:PRESET")
        spec = (kind, preset)
    if (checkpoint is None) == (spec is None):
        raise ValueError("give one of checkpoint and untrained")
    if int(sample_batch) < 1:
        raise ValueError(f"sample_batch: {sample_batch} must be at least 1")
    pairs = _native.export_onnx(
        os.fspath(out),
        None if checkpoint is None else os.fspath(checkpoint),
        spec,
        int(seed),
        None if sample is None else os.fspath(sample),
        int(sample_batch),
        backend or _native.DEFAULT_BACKEND,
    )
    return dict(pairs)


def ts_inputs(
    checkpoint: Path,
    points: Any,
    colours: Any,
    classes: Any,
    *,
    backend: Optional[str] = None,
) -> Dict[str, np.ndarray]:
    """The inputs of VI-Net's exported translation-and-size graph (the run's ``ts``
    checkpoint) for ``B`` instances: ``points`` ``(B, N, 3)`` centred by their mean (flipped
    camera frame, metres), ``colours`` ``(B, N, 3)`` as ``rgb / 255``, ``classes`` their
    0-based categories. Returns a dict of arrays by the graph's input names, with the
    neighbourhoods (farthest points, ball query, three nearest) the graph cannot compute,
    computed as the library does (``docs/deployment.md``)."""
    p = np.ascontiguousarray(points, dtype=np.float32)
    c = np.ascontiguousarray(colours, dtype=np.float32)
    check_shape(p, "points", (None, None, 3))
    check_shape(c, "colours", p.shape)
    ids = [int(k) for k in np.asarray(classes).reshape(-1)]
    if len(ids) != p.shape[0]:
        raise ValueError(f"classes: {len(ids)} for {p.shape[0]} instances")
    if p.shape[0] == 0:
        raise ValueError("points: no instances")
    return dict(
        _native.ts_inputs(
            os.fspath(checkpoint), p, c, ids, backend or _native.DEFAULT_BACKEND
        )
    )
