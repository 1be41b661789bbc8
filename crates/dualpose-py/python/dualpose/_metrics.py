"""The evaluators: NOCS mAP and DualPoseNet's combined metric from a folder of result pickles or
from in-memory frames, and the instance-level ADD / ADD-S metrics on arrays."""

from __future__ import annotations

import json as _json
import os
from typing import Any, Dict, Iterable, Mapping, Union

import numpy as np

from . import _native
from ._arrays import float_array, optional_path, poses

_IOU_MODES = ("legacy", "fixed")


def _iou(iou: str) -> str:
    if iou not in _IOU_MODES:
        raise ValueError(f"iou: {iou!r}; expected 'legacy' or 'fixed'")
    return iou


def _report(text: str, ap: Dict[str, Any]) -> Dict[str, Any]:
    report = _json.loads(text)
    report["curves"] = {
        key: np.array([np.nan if v is None else v for v in values], dtype=np.float64)
        for key, values in report["curves"].items()
    }
    report["ap"] = ap
    return report


def score_results(
    folder: Union[str, os.PathLike],
    *,
    iou: str = "legacy",
    skip_bad: bool = False,
    json: Union[str, os.PathLike, None] = None,
    curves: Union[str, os.PathLike, None] = None,
) -> Dict[str, Any]:
    """Scores every NOCS "final results" pickle (``*.pkl``, one dict or a list of dicts) under
    ``folder``, exactly as ``dualpose metrics --results folder`` does.

    ``iou`` is ``"legacy"`` (the NOCS evaluator's 3D IoU, every published number) or ``"fixed"``
    (CATRE's correction). With ``skip_bad``, unreadable files are listed in ``"skipped"`` instead
    of raising. ``json`` and ``curves`` write the JSON report and the mAP curves PNG there.

    Returns the report of ``dualpose metrics --json`` as a dict (percent; ``None`` where a value
    is undefined), its ``"curves"`` as float64 arrays (NaN where undefined), plus ``"ap"``: the
    threshold grids and every average precision in percent, one row per class and a last row for
    the mean (``"iou"`` (7, 101), ``"pose"`` (7, 62, 22) over degrees x cm, ``"combined"``
    (7, 3, 3, 3) over IoU x degrees x relative shift, ``"num_gt"``, ``"num_pred"``), and
    ``"skipped"``.

    Raises ``FileNotFoundError`` when the folder or its pickles are missing, ``ValueError`` for a
    malformed pickle (the message names the file and key).
    """
    text, ap, skipped = _native.score_folder(
        os.fspath(folder), _iou(iou), bool(skip_bad), optional_path(json), optional_path(curves)
    )
    report = _report(text, ap)
    report["skipped"] = list(skipped)
    return report


def score_frames(
    frames: Union[Mapping[str, Any], Iterable[Mapping[str, Any]]], *, iou: str = "legacy"
) -> Dict[str, Any]:
    """Scores in-memory result frames, each a dict with the keys of a NOCS results pickle
    (``gt_class_ids``, ``gt_RTs``, ``gt_scales``, ``gt_handle_visibility``, ``pred_class_ids``,
    ``pred_scores``, ``pred_RTs``, ``pred_scales``; numpy arrays or lists), with the same reader
    and evaluator as :func:`score_results`, so a peer's evaluation script can call it in place of
    its own copy of the NOCS script. Returns the same report (without ``"skipped"``).
    """
    if isinstance(frames, Mapping):
        frames = [frames]
    text, ap = _native.score_frame_list(list(frames), _iou(iou))
    return _report(text, ap)


def _distances(model: Any, gt: Any, estimate: Any, symmetric: bool) -> Union[float, np.ndarray]:
    points = float_array(model, "model", (None, 3))
    gt_poses, single = poses(gt, "gt")
    estimates, _ = poses(estimate, "estimate")
    d = np.array(_native.pose_distances(points, gt_poses, estimates, symmetric))
    return float(d[0]) if single else d


def add(model: Any, gt: Any, estimate: Any) -> Union[float, np.ndarray]:
    """ADD: the mean distance between the model points (n, 3) posed by ``gt`` and by
    ``estimate`` (rigid 4x4 or 3x4 poses, or stacks of them), in the model's unit. One pose pair
    gives a float, stacks an array."""
    return _distances(model, gt, estimate, False)


def add_s(model: Any, gt: Any, estimate: Any) -> Union[float, np.ndarray]:
    """ADD-S as the YCB-Video toolbox: each point posed by ``gt`` to its nearest point posed by
    ``estimate``, averaged (exact, with a k-d tree). Arguments as :func:`add`."""
    return _distances(model, gt, estimate, True)


def adds_auc(distances: Any, max_distance: float = 0.1) -> float:
    """The YCB-Video toolbox's area under the accuracy-threshold curve up to ``max_distance``
    (0.1 m), in [0, 1]; ``inf`` or NaN counts as a failure (a missed detection)."""
    d = float_array(distances, "distances", (None,))
    return _native.adds_auc(d.tolist(), float(max_distance))


def accuracy_below(distances: Any, threshold: float = 0.02) -> float:
    """The fraction of distances strictly below ``threshold`` (the toolbox's "< 2 cm")."""
    d = float_array(distances, "distances", (None,))
    return _native.accuracy_below(d.tolist(), float(threshold))


def linemod_accuracy(distances: Any, diameter: Any) -> float:
    """LineMOD's ADD(-S) accuracy: the fraction of distances strictly below 10 % of the object
    diameter (one diameter, or one per distance, in the distances' unit)."""
    d = float_array(distances, "distances", (None,))
    diameters = np.broadcast_to(float_array(diameter, "diameter"), d.shape)
    return _native.linemod_accuracy(d.tolist(), diameters.tolist())
