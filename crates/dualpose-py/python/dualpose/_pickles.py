"""numpy-exact pickles: any pickle of numpy's subset, NOCS result files and detection files."""

from __future__ import annotations

import os
from typing import Any, Dict, Iterable, List, Mapping, Union

from . import _native

Path = Union[str, os.PathLike]


def read_pickle(path: Path) -> Any:
    """Reads a pickle of dicts, lists, tuples, numbers, strings, bytes and numpy arrays and
    scalars (protocols 2 to 5, numpy 1 and 2), as ``pickle.load`` would, without running any
    code from the file."""
    return _native.read_pickle(os.fspath(path))


def write_pickle(path: Path, obj: Any, protocol: int = 2) -> None:
    """Writes ``obj`` (the types :func:`read_pickle` reads) as a pickle of ``protocol`` (2 or 3,
    which every numpy loads), atomically: the file is either the old one or the complete new
    one."""
    _native.write_pickle(os.fspath(path), obj, int(protocol))


def read_results(path: Path) -> List[Dict[str, Any]]:
    """Reads a NOCS results pickle (one dict or a list of dicts) with the evaluator's reader:
    its frames, each a dict of the keys the evaluator uses, as numpy arrays."""
    return _native.read_results(os.fspath(path))


def write_results(
    path: Path, frames: Union[Mapping[str, Any], Iterable[Mapping[str, Any]]]
) -> None:
    """Writes result frames (dicts with a results pickle's keys) as one protocol-2 pickle, as the
    NOCS tool chains do, after checking them with the evaluator's reader: one frame as a dict,
    several as a list. Atomic."""
    if isinstance(frames, Mapping):
        frames = [frames]
    _native.write_results(os.fspath(path), list(frames))


def read_detections(path: Path) -> Dict[str, Any]:
    """Reads a detection pickle (DualPoseNet's segmentation results, or SPD's Mask R-CNN results
    with ``class_ids``, ``scores``, ``rois``, ``masks``), checked as the data reader reads it."""
    return _native.read_detections(os.fspath(path))


def write_detections(path: Path, detections: Mapping[str, Any], protocol: int = 2) -> None:
    """Writes a detection dict after checking it as :func:`read_detections` reads it. Atomic."""
    _native.write_detections(os.fspath(path), dict(detections), int(protocol))


def generated_results(images: int, seed: int = 7) -> List[Dict[str, Any]]:
    """``images`` generated REAL275-like result frames (2 to 6 objects, predictions a few degrees
    and centimetres off, misses, class confusions), the same for the same ``seed``: the frames of
    ``dualpose bench metrics``."""
    if images < 1:
        raise ValueError(f"images: {images}; at least 1")
    return _native.generated_results(int(images), int(seed))
