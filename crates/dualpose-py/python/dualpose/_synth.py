"""The synthetic dataset generator, with the settings of ``dualpose synth``."""

from __future__ import annotations

import json
import os
from typing import Any, Callable, Dict, Optional, Union

from . import _native

Progress = Union[bool, Callable[[str, int, int, str], Any], None]


def synth(
    out: Union[str, os.PathLike],
    *,
    images: int,
    style: str = "camera",
    seed: int = 0,
    objects_seed: Optional[int] = None,
    colours_seed: Optional[int] = None,
    views_per_scene: Optional[int] = None,
    train_models: Optional[int] = None,
    test_models: Optional[int] = None,
    test_fraction: Optional[float] = None,
    holdout_fraction: Optional[float] = None,
    depth_noise_mm: Optional[float] = None,
    depth_holes: Optional[float] = None,
    detection_noise: Optional[bool] = None,
    threads: Optional[int] = None,
    progress: Progress = False,
) -> Dict[str, Any]:
    """Generates a dataset in ``out`` (created; it must be empty or missing), as
    ``dualpose synth --out out --style style --images images ...``.

    ``style`` is ``"camera"`` (CAMERA25-like) or ``"real"`` (REAL275-like) category-level data, or
    ``"ycb"`` (YCB-Video) or ``"linemod"`` (DenseFusion's LineMOD) instance-level data. The other
    settings are those of ``dualpose synth`` and ``[data.synthesize]``; ``None`` keeps the
    generator's default. The same seed gives the same files; ``objects_seed`` draws the objects
    (shapes, colours) from a seed of their own, so ``seed`` then draws only the scenes;
    ``colours_seed`` recolours the instance-level objects alone (the same shapes and scenes). The GIL is released while it runs;
    ``progress=True`` draws a bar on stderr and a callable receives
    ``(label, done, total, message)``.

    Returns the summary: per split the images (``"images"``, NOCS styles) or frames
    (``"frames"``, instance styles), the instances or objects, and ``"seconds"``.
    """
    settings: Dict[str, Any] = {
        "root": os.fspath(out),
        "style": style,
        "images": images,
        "seed": seed,
    }
    optional = {
        "objects_seed": objects_seed,
        "colours_seed": colours_seed,
        "views_per_scene": views_per_scene,
        "train_models": train_models,
        "test_models": test_models,
        "test_fraction": test_fraction,
        "holdout_fraction": holdout_fraction,
        "depth_noise_mm": depth_noise_mm,
        "depth_holes": depth_holes,
        "detection_noise": detection_noise,
        "threads": threads,
    }
    settings.update({k: v for k, v in optional.items() if v is not None})
    summary = json.loads(_native.synth(json.dumps(settings), progress))
    summary["root"] = os.fspath(out)
    return summary
