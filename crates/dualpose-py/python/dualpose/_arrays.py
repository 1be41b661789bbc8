"""Argument conversion for the native module: numpy arrays of the dtype, shape and memory order
it reads, converted when that loses nothing and refused otherwise with a message naming the
argument."""

from __future__ import annotations

import os
from typing import Any, Optional, Sequence, Tuple

import numpy as np


def _shape_text(shape: Sequence[Optional[int]]) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"


def check_shape(array: np.ndarray, name: str, *shapes: Sequence[Optional[int]]) -> None:
    """Refuses `array` unless its shape matches one of `shapes` (None: any length)."""
    for shape in shapes:
        if array.ndim == len(shape) and all(
            s is None or s == d for s, d in zip(shape, array.shape)
        ):
            return
    expected = " or ".join(_shape_text(s) for s in shapes)
    raise ValueError(f"{name}: shape {array.shape}, expected {expected}")


def float_array(value: Any, name: str, *shapes: Sequence[Optional[int]]) -> np.ndarray:
    """`value` as a C-contiguous float64 array (from any boolean, integer or float array)."""
    array = np.asarray(value)
    if array.dtype.kind not in "biuf":
        raise ValueError(
            f"{name}: dtype {array.dtype} is not numeric (a float or integer array is expected)"
        )
    array = np.ascontiguousarray(array, dtype=np.float64)
    if shapes:
        check_shape(array, name, *shapes)
    return array


def uint8_array(value: Any, name: str, hint: str) -> np.ndarray:
    """`value` as a C-contiguous uint8 array: uint8 as is, other integers when every value fits."""
    array = np.asarray(value)
    if array.dtype.kind in "iu" and array.dtype != np.uint8:
        if array.size and (array.min() < 0 or array.max() > 255):
            raise ValueError(
                f"{name}: values {array.min()}..{array.max()} do not fit in uint8 ({hint})"
            )
        array = array.astype(np.uint8)
    elif array.dtype != np.uint8:
        raise ValueError(f"{name}: dtype {array.dtype}; expected uint8 ({hint})")
    return np.ascontiguousarray(array)


def color_image(value: Any) -> np.ndarray:
    """An (H, W, 3) uint8 colour image; RGBA loses its alpha as the PNG reader does."""
    array = uint8_array(
        value,
        "color",
        "8-bit RGB, 0-255; scale a float image in [0, 1] by 255 and round it first",
    )
    check_shape(array, "color", (None, None, 3), (None, None, 4))
    return np.ascontiguousarray(array[:, :, :3])


def depth_map(value: Any) -> np.ndarray:
    """An (H, W) depth map as float64 (its unit is the caller's `depth_scale`)."""
    array = np.asarray(value)
    if array.dtype.kind not in "iuf":
        raise ValueError(
            f"depth: dtype {array.dtype}; expected an integer or float depth map (uint16 millimetres for NOCS)"
        )
    return float_array(array, "depth", (None, None))


def instance_mask(value: Any) -> np.ndarray:
    """An (H, W) uint8 instance mask; a boolean mask is one object (True becomes 255)."""
    array = np.asarray(value)
    if array.dtype == np.bool_:
        array = np.where(array, 255, 0).astype(np.uint8)
    array = uint8_array(array, "mask", "instance ids per pixel, 0 and 255 background")
    check_shape(array, "mask", (None, None))
    return array


def intrinsics(value: Any) -> Tuple[float, float, float, float]:
    """`(fx, fy, cx, cy)` from four numbers or a 3x3 camera matrix."""
    array = float_array(value, "intrinsics", (4,), (3, 3))
    if array.shape == (3, 3):
        return (array[0, 0], array[1, 1], array[0, 2], array[1, 2])
    return tuple(float(v) for v in array)  # type: ignore[return-value]


def poses(value: Any, name: str) -> Tuple[np.ndarray, bool]:
    """Rigid poses as an (n, 4, 4) or (n, 3, 4) float64 array, and whether one pose was given."""
    array = float_array(value, name, (4, 4), (3, 4), (None, 4, 4), (None, 3, 4))
    if array.ndim == 2:
        return array[np.newaxis], True
    return array, False


def optional_path(value: Any) -> Optional[str]:
    """A path argument as a string, or None."""
    return None if value is None else os.fspath(value)
