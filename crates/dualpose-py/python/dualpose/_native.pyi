"""Type stubs of ``dualpose._native``, the Rust half of the package (built from
crates/dualpose-py/src). Users call the functions of :mod:`dualpose`, which check and convert the
arguments; these take exactly the types below."""

from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

Progress = Union[bool, Callable[[str, int, int, str], Any], None]

__version__: str
CLASS_NAMES: List[str]
DATASETS_JSON: str
BACKENDS: List[str]
DEFAULT_BACKEND: str

class CorruptedError(OSError):
    """A file does not match the checksum recorded for it."""

def score_folder(
    folder: str, iou: str, skip_bad: bool, json: Optional[str], curves: Optional[str]
) -> Tuple[str, Dict[str, Any], List[str]]:
    """Scores every ``*.pkl`` under ``folder``: (report JSON, AP arrays, skipped files)."""

def score_frame_list(frames: Sequence[Mapping[str, Any]], iou: str) -> Tuple[str, Dict[str, Any]]:
    """Scores in-memory frames: (report JSON, AP arrays)."""

def pose_distances(
    model: npt.NDArray[np.float64],
    gt: npt.NDArray[np.float64],
    estimate: npt.NDArray[np.float64],
    symmetric: bool,
) -> List[float]:
    """ADD (ADD-S with ``symmetric``) of (n, 3) points for (k, 4, 4) pose pairs."""

def adds_auc(distances: List[float], max_distance: float) -> float: ...
def accuracy_below(distances: List[float], threshold: float) -> float: ...
def linemod_accuracy(distances: List[float], diameters: List[float]) -> float: ...
def read_pickle(path: str) -> Any: ...
def write_pickle(path: str, object: Any, protocol: int) -> None: ...
def read_results(path: str) -> List[Dict[str, Any]]: ...
def write_results(path: str, frames: Sequence[Mapping[str, Any]]) -> None: ...
def read_detections(path: str) -> Dict[str, Any]: ...
def write_detections(path: str, detections: Mapping[str, Any], protocol: int) -> None: ...
def generated_results(images: int, seed: int) -> List[Dict[str, Any]]: ...
def synth(settings: str, progress: Progress = None) -> str:
    """Generates a dataset from the JSON of ``[data.synthesize]``'s keys: the summary JSON."""

def read_color_png(path: str) -> npt.NDArray[np.uint8]: ...
def read_depth_png(path: str) -> npt.NDArray[np.uint16]: ...
def read_mask_png(path: str) -> npt.NDArray[np.uint8]: ...
def read_meta_classes(path: str) -> List[Tuple[int, int]]: ...
def observed_points(
    color: npt.NDArray[np.uint8],
    depth: npt.NDArray[np.float64],
    mask: npt.NDArray[np.uint8],
    intrinsics: Tuple[float, float, float, float],
    instance_id: int,
    depth_scale: float,
) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
def spherical_maps(
    points: npt.NDArray[np.float32], colours: npt.NDArray[np.float32], grid: int
) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], Tuple[float, float, float]]: ...
def ts_inputs(
    checkpoint: str,
    points: npt.NDArray[np.float32],
    colours: npt.NDArray[np.float32],
    classes: List[int],
    backend: str,
) -> Dict[str, npt.NDArray[Any]]: ...
def export_onnx(
    out: str,
    checkpoint: Optional[str],
    untrained: Optional[Tuple[str, str]],
    seed: int,
    sample: Optional[str],
    sample_batch: int,
    backend: str,
) -> List[Tuple[str, str]]: ...

class Predictor:
    """A loaded checkpoint."""

    @staticmethod
    def load(
        checkpoint: str, backend: str, config: Optional[str] = None, overrides: List[str] = ...
    ) -> "Predictor": ...
    def predict(
        self,
        color: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.float64],
        mask: npt.NDArray[np.uint8],
        intrinsics: Tuple[float, float, float, float],
        classes: List[Tuple[int, int]],
        refine: bool,
        iterative: bool,
        depth_scale: float,
        overlay: Optional[str] = None,
        progress: Progress = None,
    ) -> str:
        """The objects as the JSON of ``dualpose infer``."""
    @property
    def class_names(self) -> List[Tuple[int, str]]: ...
    @property
    def checkpoint(self) -> str: ...
    @property
    def backend(self) -> str: ...
    @property
    def settings_source(self) -> str: ...
