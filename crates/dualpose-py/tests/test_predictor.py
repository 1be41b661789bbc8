"""A trained model from Python against `dualpose infer` on a generated frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

import dualpose
from conftest import REPO, assert_releases_gil

INTRINSICS = (591.0125, 590.16775, 322.525, 244.11084)


@pytest.fixture(scope="module")
def frame(tiny_run):
    run, data = tiny_run
    prefix = data / "Real" / "test" / "scene_1" / "0000"
    files = {
        k: f"{prefix}_{k}.{'txt' if k == 'meta' else 'png'}"
        for k in ("color", "depth", "mask", "meta")
    }
    return run, files


def _cli_objects(cli, run, files, tmp_path, *extra):
    text = cli(
        "infer",
        "--checkpoint",
        run,
        "--color",
        files["color"],
        "--depth",
        files["depth"],
        "--mask",
        files["mask"],
        "--meta",
        files["meta"],
        "--intrinsics",
        ",".join(map(str, INTRINSICS)),
        "--overlay",
        tmp_path / "cli.png",
        *extra,
    )
    return json.loads(text[text.index("[") : text.rindex("]") + 1])


def _assert_objects_equal(python, cli_objects):
    assert len(python) == len(cli_objects) > 0
    for p, c in zip(python, cli_objects):
        assert p.keys() == c.keys()
        for key, value in c.items():
            if key in ("pose", "rotation", "translation", "size", "box_corners"):
                np.testing.assert_allclose(p[key], np.asarray(value), atol=1e-6, rtol=0)
            elif key in ("scale",):
                assert p[key] == pytest.approx(value, abs=1e-6)
            elif key == "refinement" and value is not None:
                np.testing.assert_allclose(p[key], value, atol=1e-6)
            else:
                assert p[key] == value, key


@pytest.mark.parametrize("refine", [False, True])
def test_predict_equals_dualpose_infer(frame, cli, tmp_path, refine):
    run, files = frame
    expected = _cli_objects(cli, run, files, tmp_path, *(["--refine"] if refine else []))
    predictor = dualpose.Predictor.load(run)
    assert predictor.backend == "flex" and predictor.settings_source.endswith("config.toml")
    objects = predictor.predict(
        dualpose.read_color(files["color"]),
        dualpose.read_depth(files["depth"]),
        dualpose.read_mask(files["mask"]),
        INTRINSICS,
        classes=files["meta"],
        refine=refine,
        overlay=tmp_path / "py.png",
    )
    _assert_objects_equal(objects, expected)
    assert objects[0]["pose"].shape == (4, 4)
    assert objects[0]["estimate"] == ("refined" if refine else "explicit")
    assert (tmp_path / "py.png").read_bytes() == (tmp_path / "cli.png").read_bytes()
    # One loaded model serves both kinds of estimate, in either order.
    again = predictor.predict(
        dualpose.read_color(files["color"]),
        dualpose.read_depth(files["depth"]),
        dualpose.read_mask(files["mask"]),
        INTRINSICS,
        classes=files["meta"],
        refine=not refine,
    )
    assert again[0]["estimate"] == ("explicit" if refine else "refined")


def test_inputs_convert_when_safe(frame):
    run, files = frame
    predictor = dualpose.Predictor.load(run)
    color = dualpose.read_color(files["color"])
    depth = dualpose.read_depth(files["depth"])
    mask = dualpose.read_mask(files["mask"])
    base = predictor.predict(color, depth, mask, INTRINSICS)
    rgba = np.concatenate([color, np.full(color.shape[:2] + (1,), 255, np.uint8)], axis=2)
    k = np.array([[INTRINSICS[0], 0, INTRINSICS[2]], [0, INTRINSICS[1], INTRINSICS[3]], [0, 0, 1]])
    other = predictor.predict(
        np.asfortranarray(rgba).astype(np.int64),
        depth.astype(np.float32) / 1000.0,
        mask.astype(np.int32),
        k,
        depth_scale=1000.0,
    )
    _assert_objects_equal(
        other,
        [
            {
                **o,
                **{
                    key: o[key].tolist()
                    for key in ("pose", "rotation", "translation", "size", "box_corners")
                },
            }
            for o in base
        ],
    )
    named = predictor.predict(
        color,
        depth,
        mask,
        INTRINSICS,
        classes={
            int(i): dualpose.CLASS_NAMES[c] for i, c in dualpose.read_meta(files["meta"]) if c
        },
    )
    assert all(o["class"] is None or o["class"] in dualpose.CLASS_NAMES for o in named)
    assert any(o["class"] is not None for o in named)


def test_bad_inputs_raise_the_right_exception(frame, tmp_path):
    run, files = frame
    predictor = dualpose.Predictor.load(run)
    color = dualpose.read_color(files["color"])
    depth = dualpose.read_depth(files["depth"])
    mask = dualpose.read_mask(files["mask"])
    with pytest.raises(ValueError, match="color.*float"):
        predictor.predict(color / 255.0, depth, mask, INTRINSICS)
    with pytest.raises(ValueError, match="color.*shape"):
        predictor.predict(color[:, :, 0], depth, mask, INTRINSICS)
    with pytest.raises(ValueError, match="mask.*uint8"):
        predictor.predict(color, depth, mask.astype(np.int32) + 300, INTRINSICS)
    with pytest.raises(ValueError, match="`depth`.*colour image"):
        predictor.predict(color, depth[:-1], mask, INTRINSICS)
    with pytest.raises(ValueError, match="intrinsics"):
        predictor.predict(color, depth, mask, (-1.0, 500.0, 320.0, 240.0))
    with pytest.raises(ValueError, match="intrinsics.*shape"):
        predictor.predict(color, depth, mask, (500.0, 320.0))
    with pytest.raises(ValueError, match="depth_scale"):
        predictor.predict(color, depth, mask, INTRINSICS, depth_scale=0)
    with pytest.raises(ValueError, match="unknown class 'cup'"):
        predictor.predict(color, depth, mask, INTRINSICS, classes={1: "cup"})
    with pytest.raises(ValueError, match="no instance"):
        predictor.predict(color, depth, np.zeros_like(mask), INTRINSICS)
    with pytest.raises(FileNotFoundError, match="no second stage"):
        predictor.predict(color, depth, mask, INTRINSICS, iterative=True)
    with pytest.raises(ValueError, match="backend"):
        dualpose.Predictor.load(run, backend="cuda")
    with pytest.raises(FileNotFoundError, match="nowhere"):
        dualpose.Predictor.load(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="not a checkpoint"):
        dualpose.Predictor.load(tmp_path / "empty")
    # The predictor still works after refused calls.
    assert predictor.predict(color, depth, mask, INTRINSICS)


def test_predict_releases_the_gil(frame):
    run, files = frame
    predictor = dualpose.Predictor.load(run)
    args = (
        dualpose.read_color(files["color"]),
        dualpose.read_depth(files["depth"]),
        dualpose.read_mask(files["mask"]),
        INTRINSICS,
    )
    assert_releases_gil(predictor.predict, *args, refine=True)


YCB_INTRINSICS = (1066.778, 1067.487, 312.9869, 241.3109)


def test_the_second_stage_equals_dualpose_infer_iterative(tiny_iterative_run, tmp_path_factory, cli):
    run = tiny_iterative_run
    folder = run.parent
    prefix = str(sorted((folder / "data" / "data").rglob("*-color.png"))[0])[: -len("-color.png")]
    color, depth, mask = (f"{prefix}-{k}.png" for k in ("color", "depth", "label"))
    text = cli(
        "infer",
        "--checkpoint",
        run,
        "--color",
        color,
        "--depth",
        depth,
        "--depth-scale",
        "0.1",
        "--mask",
        mask,
        "--iterative",
        "--intrinsics",
        ",".join(map(str, YCB_INTRINSICS)),
        "--overlay",
        tmp_path_factory.mktemp("overlay") / "o.png",
    )
    expected = json.loads(text[text.index("[") : text.rindex("]") + 1])
    predictor = dualpose.Predictor.load(run)
    arrays = (dualpose.read_color(color), dualpose.read_depth(depth), dualpose.read_mask(mask))
    objects = predictor.predict(*arrays, YCB_INTRINSICS, iterative=True, depth_scale=0.1)
    _assert_objects_equal(objects, expected)
    assert {o["estimate"] for o in objects} == {"iterative"}
    plain = predictor.predict(*arrays, YCB_INTRINSICS, depth_scale=0.1)
    assert {o["estimate"] for o in plain} == {"explicit"}
    # The run's own class names: YCB-Video's objects, by label value; NOCS's are refused.
    assert predictor.class_names[13] == "024_bowl" and len(predictor.class_names) == 21
    label = int(objects[0]["instance_id"])
    named = predictor.predict(
        *arrays, YCB_INTRINSICS, classes={label: predictor.class_names[label]}, depth_scale=0.1
    )
    assert named[0]["class"] == predictor.class_names[label] and named[0]["class_id"] == label
    with pytest.raises(ValueError, match="unknown class 'bowl' for this run.*024_bowl"):
        predictor.predict(*arrays, YCB_INTRINSICS, classes={label: "bowl"}, depth_scale=0.1)


def test_a_vinet_run_predicts_as_dualpose_infer(tiny_run, tiny_vinet_run, cli, tmp_path):
    _, data = tiny_run
    run = tiny_vinet_run
    assert (run / "ts" / "checkpoints").is_dir()
    prefix = data / "Real" / "test" / "scene_1" / "0000"
    files = {
        k: f"{prefix}_{k}.{'txt' if k == 'meta' else 'png'}"
        for k in ("color", "depth", "mask", "meta")
    }
    expected = _cli_objects(cli, run, files, tmp_path)
    predictor = dualpose.Predictor.load(run)
    arrays = (
        dualpose.read_color(files["color"]),
        dualpose.read_depth(files["depth"]),
        dualpose.read_mask(files["mask"]),
        INTRINSICS,
    )
    objects = predictor.predict(*arrays, classes=files["meta"])
    _assert_objects_equal(objects, expected)
    assert {o["estimate"] for o in objects} == {"vinet"}
    rotation = objects[0]["rotation"]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-5)
    # Refinement and the second stage are DualPoseNet's; VI-Net's size head needs the classes.
    for kwargs, named in (({"refine": True}, "refine"), ({"iterative": True}, "iterative")):
        with pytest.raises(ValueError, match=named):
            predictor.predict(*arrays, classes=files["meta"], **kwargs)
    with pytest.raises(ValueError, match="class"):
        predictor.predict(*arrays)


def test_a_corrupted_checkpoint_raises_corrupted_error(tiny_run, tmp_path):
    import shutil

    run, _ = tiny_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    newest = sorted((copy / "checkpoints").glob("step-*"))[-1]
    weights = newest / "model.bpk"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0x10
    weights.write_bytes(bytes(data))
    for load in (
        lambda: dualpose.Predictor.load(copy),
        lambda: dualpose.export_onnx(tmp_path / "m.onnx", copy),
    ):
        with pytest.raises(dualpose.CorruptedError, match="model.bpk.*corrupted") as raised:
            load()
        assert isinstance(raised.value, OSError)
    assert not (tmp_path / "m.onnx").exists()
