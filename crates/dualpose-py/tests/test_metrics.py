"""The evaluators from Python against `dualpose metrics --json` and the reference values."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import dualpose


def assert_same(python, reference, path="report"):
    """Every key of the JSON `reference` is in `python` with the same value (arrays compared as
    lists, NaN standing for null)."""
    if isinstance(reference, dict):
        assert isinstance(python, dict), path
        for key, value in reference.items():
            assert key in python, f"{path}: missing {key!r}"
            assert_same(python[key], value, f"{path}[{key!r}]")
    elif isinstance(reference, list):
        values = list(python)
        assert len(values) == len(reference), path
        for i, (a, b) in enumerate(zip(values, reference)):
            assert_same(a, b, f"{path}[{i}]")
    elif reference is None:
        assert python is None or (isinstance(python, float) and math.isnan(python)), path
    else:
        assert python == reference, f"{path}: {python!r} != {reference!r}"


@pytest.mark.parametrize("iou", ["legacy", "fixed"])
@pytest.mark.parametrize("which", ["generated_folder", "fixture_folder"])
def test_a_folder_scores_as_the_command_line(which, iou, request, cli, tmp_path):
    folder = request.getfixturevalue(which)
    cli(
        "metrics",
        "--results",
        folder,
        "--iou",
        iou,
        "--json",
        tmp_path / "m.json",
        "--curves",
        tmp_path / "c.png",
    )
    reference = json.loads((tmp_path / "m.json").read_text())
    report = dualpose.score_results(folder, iou=iou, json=tmp_path / "p.json")
    assert_same(report, reference)
    assert json.loads((tmp_path / "p.json").read_text()) == reference
    assert report["skipped"] == []
    assert report["iou_mode"] == iou


def test_the_ap_arrays_equal_the_reference_evaluator(fixture_folder):
    reference = json.loads((fixture_folder / "reference_metrics.json").read_text())
    for mode in ("legacy", "fixed"):
        ap = dualpose.score_results(fixture_folder, iou=mode)["ap"]
        ref = reference[mode]
        assert ap["classes"] == ["bottle", "bowl", "camera", "can", "laptop", "mug", "mean"]
        np.testing.assert_allclose(ap["iou"] / 100, ref["iou_aps"], atol=1e-12)
        np.testing.assert_allclose(ap["pose"] / 100, ref["pose_aps"], atol=1e-12)
        np.testing.assert_allclose(ap["combined"] / 100, ref["combined_aps"], atol=1e-12)
        assert ap["iou"].shape == (7, 101) and ap["pose"].shape == (7, 62, 22)
        assert ap["degrees"][-1] == 360 and ap["shifts_cm"][-1] == 100


def test_the_arrays_entry_point_equals_the_folder_entry_point(generated_folder):
    frames = [f for p in sorted(generated_folder.glob("*.pkl")) for f in dualpose.read_results(p)]
    assert len(frames) == 40
    by_folder = dualpose.score_results(generated_folder)
    by_frames = dualpose.score_frames(frames)
    del by_folder["skipped"]
    assert by_frames.keys() == by_folder.keys()
    for key in by_folder:
        if key in ("curves", "ap"):
            for name, value in by_folder[key].items():
                np.testing.assert_array_equal(by_frames[key][name], value)
        else:
            assert by_frames[key] == by_folder[key], key


def _box_frame(dtype=np.float32):
    """A frame as a peer's script holds it: one GT bottle and a perfect prediction."""
    pose = np.eye(4, dtype=dtype)
    pose[:3, :3] *= 0.2
    pose[:3, 3] = [0.1, 0.0, 0.8]
    scales = np.array([[0.5, 0.7, 0.5]], dtype=dtype)
    return {
        "gt_class_ids": np.array([1], dtype=np.int32),
        "gt_RTs": pose[np.newaxis],
        "gt_scales": scales,
        "gt_handle_visibility": np.array([1]),
        "pred_class_ids": [1],
        "pred_scores": np.array([0.9], dtype=dtype),
        "pred_RTs": pose[np.newaxis].copy(),
        "pred_scales": scales.copy(),
    }


def test_in_memory_frames_of_any_numeric_dtype_score():
    for dtype in (np.float32, np.float64):
        report = dualpose.score_frames(_box_frame(dtype))
        assert report["per_class"]["bottle"]["nocs"]["iou50"] == 100.0
        assert report["per_class"]["bottle"]["nocs"]["5deg2cm"] == 100.0
        assert report["num_images"] == 1
        # The mean runs over the six classes; the five without GT or predictions score 0.
        assert report["nocs"]["iou50"] == pytest.approx(100 / 6)


def test_bad_frames_and_arguments_raise_value_errors_naming_them(tmp_path):
    frame = _box_frame()
    del frame["gt_RTs"]
    with pytest.raises(ValueError, match=r"frames\[0\].*gt_RTs"):
        dualpose.score_frames([frame])
    frame = _box_frame()
    frame["pred_RTs"] = frame["pred_RTs"].astype(complex)
    with pytest.raises(ValueError, match=r"frames\[0\]\['pred_RTs'\].*c16"):
        dualpose.score_frames([frame])
    with pytest.raises(ValueError, match="iou"):
        dualpose.score_frames([_box_frame()], iou="exact")
    with pytest.raises(ValueError, match="no frames"):
        dualpose.score_frames([])
    with pytest.raises(FileNotFoundError, match="nowhere"):
        dualpose.score_results(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no result pickles"):
        dualpose.score_results(tmp_path / "empty")


def test_a_bad_pickle_is_named_or_skipped(generated_folder, tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    for p in sorted(generated_folder.glob("*.pkl"))[:3]:
        (folder / p.name).write_bytes(p.read_bytes())
    (folder / "broken.pkl").write_bytes(b"\x80\x02not a pickle")
    with pytest.raises(ValueError, match="broken.pkl"):
        dualpose.score_results(folder)
    report = dualpose.score_results(folder, skip_bad=True)
    assert report["num_images"] == 3
    assert len(report["skipped"]) == 1 and "broken.pkl" in report["skipped"][0]


def _rotation_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _pose(rotation, translation):
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def test_add_and_add_s_on_arrays():
    rng = np.random.default_rng(0)
    model = rng.normal(size=(200, 3)) * 0.05
    gt = _pose(_rotation_z(0.3), [0.1, 0.0, 0.7])
    shifted = _pose(_rotation_z(0.3), [0.1, 0.02, 0.7])
    assert dualpose.add(model, gt, gt) == 0.0
    assert dualpose.add(model, gt, shifted) == pytest.approx(0.02, abs=1e-12)
    assert dualpose.add_s(model, gt, shifted) <= dualpose.add(model, gt, shifted)
    # A ring is symmetric about z: a turn costs ADD but not ADD-S.
    angles = np.linspace(0, 2 * math.pi, 72, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1) * 0.05
    turned = _pose(_rotation_z(math.pi / 6), [0, 0, 0.7])
    straight = _pose(np.eye(3), [0, 0, 0.7])
    assert dualpose.add_s(ring, straight, turned) < 1e-12
    assert dualpose.add(ring, straight, turned) > 0.02
    stacked = dualpose.add(model, np.stack([gt, gt]), np.stack([gt, shifted])[:, :3, :])
    assert stacked.shape == (2,) and stacked[0] == 0.0
    with pytest.raises(ValueError, match="model"):
        dualpose.add(model[:, :2], gt, gt)
    with pytest.raises(ValueError, match="estimate"):
        dualpose.add(model, gt, np.eye(3))
    with pytest.raises(ValueError, match="2 poses"):
        dualpose.add(model, np.stack([gt, gt]), np.stack([gt, gt, gt]))


def test_auc_and_accuracies():
    assert dualpose.adds_auc([0.0, 0.0]) == 1.0
    assert dualpose.adds_auc([np.inf]) == 0.0
    # Every distance at 5 cm: the toolbox credits the first interval (0 to 5 cm) with the first
    # point's accuracy (1/10), then 1 up to 10 cm: (0.05 * 0.1 + 0.05 * 1) / 0.1.
    assert dualpose.adds_auc(np.full(10, 0.05)) == pytest.approx(0.55)
    assert dualpose.accuracy_below([0.01, 0.019, 0.02, 0.5]) == 0.5
    assert dualpose.linemod_accuracy([0.5, 1.5], 10.0) == 0.5
    assert dualpose.linemod_accuracy([0.5, 1.5], [4.0, 20.0]) == 0.5
    with pytest.raises(ValueError, match="max_distance"):
        dualpose.adds_auc([0.01], max_distance=0)
    with pytest.raises(ValueError, match="distances"):
        dualpose.adds_auc([["a"]])
