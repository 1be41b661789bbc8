"""RGB-D frame files as arrays, read as ``dualpose infer`` reads them."""

from __future__ import annotations

import os
from typing import List, Tuple, Union

import numpy as np

from . import _native

Path = Union[str, os.PathLike]


def read_color(path: Path) -> np.ndarray:
    """An 8-bit RGB or RGBA PNG as an (H, W, 3) uint8 array."""
    return _native.read_color_png(os.fspath(path))


def read_depth(path: Path) -> np.ndarray:
    """A depth PNG as an (H, W) uint16 array of its units: a 16-bit PNG as is, CAMERA's
    3-channel encoding decoded, with its no-depth value 32001 as 0."""
    return _native.read_depth_png(os.fspath(path))


def read_mask(path: Path) -> np.ndarray:
    """An instance mask PNG as an (H, W) uint8 array of ids (0 and 255 background)."""
    return _native.read_mask_png(os.fspath(path))


def read_meta(path: Path) -> List[Tuple[int, int]]:
    """The ``(instance id, class id)`` pairs of a NOCS ``*_meta.txt``."""
    return _native.read_meta_classes(os.fspath(path))
