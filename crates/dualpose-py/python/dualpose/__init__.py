"""DualPoseNet from Python.

- Metrics: :func:`score_results` (a folder of NOCS result pickles, as ``dualpose metrics``),
  :func:`score_frames` (in-memory frames), :func:`add`, :func:`add_s`, :func:`adds_auc`,
  :func:`accuracy_below`, :func:`linemod_accuracy`.
- Pickles: :func:`read_pickle`, :func:`write_pickle`, :func:`read_results`,
  :func:`write_results`, :func:`read_detections`, :func:`write_detections`,
  :func:`generated_results`.
- Data: :func:`synth` (the generator), :func:`read_color`, :func:`read_depth`,
  :func:`read_mask`, :func:`read_meta`.
- A trained model: :class:`Predictor` (``Predictor.load(run).predict(color, depth, mask, K)``).
- Deployment: :func:`export_onnx` (the network as an ONNX graph), :func:`observed_points` and
  :func:`spherical_maps` (what a runtime computes before the graph, ``docs/deployment.md``),
  :func:`ts_inputs` (VI-Net's translation-and-size graph's neighbourhood inputs).

Bad arguments raise ``ValueError``, file problems ``OSError`` (``FileNotFoundError`` for a
missing file, ``FileExistsError`` for an output that exists, :class:`CorruptedError` for a
checkpoint file that fails its checksum), each with a message naming the argument, file or key.
Long calls release the GIL.
"""

import json

from . import _native
from ._deploy import export_onnx, observed_points, spherical_maps, ts_inputs
from ._frames import read_color, read_depth, read_mask, read_meta
from ._metrics import (
    accuracy_below,
    add,
    add_s,
    adds_auc,
    linemod_accuracy,
    score_frames,
    score_results,
)
from ._pickles import (
    generated_results,
    read_detections,
    read_pickle,
    read_results,
    write_detections,
    write_pickle,
    write_results,
)
from ._predictor import Predictor
from ._synth import synth

__version__: str = _native.__version__
#: A file does not match the checksum recorded for it (an ``OSError``).
CorruptedError = _native.CorruptedError
#: The NOCS class names by id (0: background / distractor).
CLASS_NAMES: tuple = tuple(_native.CLASS_NAMES)
#: The dataset catalogue: for ``nocs``, ``ycb`` and ``linemod`` its ``title``, ``level``
#: (``category`` or ``instance``), ``labels`` (label → name, as ``Predictor.class_names``),
#: ``symmetric`` labels and ``cameras`` (name → ``[fx, fy, cx, cy]``).
DATASETS: dict = {
    name: {**entry, "labels": {label: text for label, text in entry["labels"]}}
    for name, entry in json.loads(_native.DATASETS_JSON).items()
}
#: The Burn backends compiled into this build, default first.
BACKENDS: tuple = tuple(_native.BACKENDS)

__all__ = [
    "BACKENDS",
    "CLASS_NAMES",
    "CorruptedError",
    "DATASETS",
    "Predictor",
    "accuracy_below",
    "add",
    "add_s",
    "adds_auc",
    "export_onnx",
    "generated_results",
    "linemod_accuracy",
    "observed_points",
    "read_color",
    "read_depth",
    "read_detections",
    "read_mask",
    "read_meta",
    "read_pickle",
    "read_results",
    "score_frames",
    "score_results",
    "spherical_maps",
    "synth",
    "ts_inputs",
    "write_detections",
    "write_pickle",
    "write_results",
]
