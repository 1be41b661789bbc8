"""A trained model's predictions: ``dualpose infer`` on numpy arrays."""

from __future__ import annotations

import json
import os
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _native
from ._arrays import color_image, depth_map, instance_mask, optional_path
from ._arrays import intrinsics as camera_intrinsics

Path = Union[str, os.PathLike]
Classes = Union[Mapping[int, Union[int, str]], Sequence[Tuple[int, Union[int, str]]], Path, None]

_ARRAYS = {
    "pose": (4, 4),
    "rotation": (3, 3),
    "translation": (3,),
    "size": (3,),
    "box_corners": (8, 3),
}


def _class_pairs(classes: Classes, known: Sequence[Tuple[int, str]]) -> List[Tuple[int, int]]:
    """`(instance id, class id)` pairs; class names are the run's own (`known`)."""
    if classes is None:
        return []
    if isinstance(classes, (str, os.PathLike)):
        return _native.read_meta_classes(os.fspath(classes))
    ids = {name: class_id for class_id, name in known}
    items = classes.items() if isinstance(classes, Mapping) else classes
    pairs = []
    for instance, cls in items:
        if isinstance(cls, str):
            if cls not in ids:
                names = ", ".join(name for _, name in known)
                raise ValueError(
                    f"classes[{instance}]: unknown class {cls!r} for this run (one of {names})"
                )
            cls = ids[cls]
        for name, value in (("instance id", instance), ("class id", cls)):
            if not 0 <= int(value) <= 255:
                raise ValueError(f"classes[{instance}]: {name} {value} is not in 0..255")
        pairs.append((int(instance), int(cls)))
    return pairs


class Predictor:
    """A trained model, ready to predict the masked objects of RGB-D frames: DualPoseNet or
    VI-Net, as the checkpoint's ``state.json`` records (a VI-Net run folder holds both of its
    networks)."""

    def __init__(self, native: Any) -> None:
        self._native = native

    @classmethod
    def load(
        cls,
        checkpoint: Path,
        backend: str = "flex",
        config: Optional[Path] = None,
        overrides: Sequence[str] = (),
    ) -> "Predictor":
        """Loads a checkpoint folder, its ``model.bpk``, or a run folder (its newest
        checkpoint) on ``backend`` (one of :data:`dualpose.BACKENDS`).

        The inference, refinement and second-stage settings are those of ``config`` (a TOML
        configuration, with ``overrides`` such as ``"refine.max_iters=20"``), else of the
        ``config.toml`` training wrote into the run folder, else the defaults, as for
        ``dualpose infer``."""
        if overrides and config is None:
            raise ValueError("overrides: they apply to a config; pass config= too")
        return cls(
            _native.Predictor.load(
                os.fspath(checkpoint), backend, optional_path(config), list(overrides)
            )
        )

    @property
    def class_names(self) -> Dict[int, str]:
        """The run's classes by class id: NOCS's categories, or the YCB-Video or LineMOD
        objects it was trained on; ``predict(classes=...)`` takes these names."""
        return dict(self._native.class_names)

    @property
    def checkpoint(self) -> str:
        """The checkpoint folder loaded."""
        return os.fspath(self._native.checkpoint)

    @property
    def backend(self) -> str:
        """The backend it runs on."""
        return self._native.backend

    @property
    def settings_source(self) -> str:
        """``"given"``, the path of the run folder's ``config.toml``, or ``"defaults"``."""
        return self._native.settings_source

    def predict(
        self,
        color: Any,
        depth: Any,
        mask: Any,
        intrinsics: Any,
        classes: Classes = None,
        refine: bool = False,
        iterative: bool = False,
        *,
        depth_scale: float = 1.0,
        overlay: Optional[Path] = None,
        progress: Union[bool, Callable[[str, int, int, str], Any], None] = False,
    ) -> List[Dict[str, Any]]:
        """Predicts every masked object of one frame, as ``dualpose infer``.

        - ``color``: (H, W, 3) uint8 RGB (RGBA loses its alpha);
        - ``depth``: (H, W) depth in units of ``depth_scale`` millimetres (1 for NOCS, LineMOD
          and the generated data; 0.1 for YCB-Video's PNGs; 1000 for a float map in metres);
        - ``mask``: (H, W) instance ids (0 and 255 background), or one object's 0 / 255 or
          boolean mask;
        - ``intrinsics``: ``(fx, fy, cx, cy)`` in pixels, or a 3x3 camera matrix;
        - ``classes``: each instance's class, as ``{instance id: class id or name}`` (the
          run's own names, :attr:`class_names`), pairs, or the path of a NOCS ``*_meta.txt``
          (VI-Net needs them: its size head is per class; so does an instance-level network with
          an object input, ``model.object_input``: the YCB-Video class index or LineMOD object id);
        - ``refine``: the refinement of pose consistency; ``iterative``: the run's second stage
          (both load on first use; DualPoseNet's, a ``ValueError`` for VI-Net);
        - ``overlay``: write the box overlay PNG there.

        Returns one dict per object with enough points: ``instance_id``, ``class_id``,
        ``class``, ``points``, ``passes``, ``pose`` (4x4 ``[[sR, t], [0, 0, 0, 1]]``, OpenCV
        camera frame, metres), ``rotation``, ``translation``, ``scale``, ``size``,
        ``box_corners``, ``refinement`` and ``estimate`` (``"explicit"``, ``"refined"``,
        ``"iterative"`` or ``"refined+iterative"``; ``"vinet"`` for a VI-Net checkpoint), the arrays as float64 numpy arrays. The GIL
        is released while it runs.
        """
        text = self._native.predict(
            color_image(color),
            depth_map(depth),
            instance_mask(mask),
            camera_intrinsics(intrinsics),
            _class_pairs(classes, self._native.class_names),
            bool(refine),
            bool(iterative),
            float(depth_scale),
            optional_path(overlay),
            progress,
        )
        objects = json.loads(text)
        for obj in objects:
            for key, shape in _ARRAYS.items():
                obj[key] = np.asarray(obj[key], dtype=np.float64).reshape(shape)
        return objects

    def __repr__(self) -> str:
        return repr(self._native)
