"""The generator from Python: the command line's settings and files, errors by name, the GIL."""

from __future__ import annotations

import filecmp
import json

import pytest

import dualpose
from conftest import assert_releases_gil

SMALL = dict(images=8, views_per_scene=4, train_models=1, test_models=1, threads=1)


def _timeless(value):
    """A JSON value without its "seconds" keys."""
    if isinstance(value, dict):
        return {k: _timeless(v) for k, v in value.items() if k != "seconds"}
    if isinstance(value, list):
        return [_timeless(v) for v in value]
    return value


def _files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def test_synth_writes_what_the_command_line_writes(tmp_path, cli):
    summary = dualpose.synth(tmp_path / "py", style="real", seed=4, **SMALL)
    assert sum(summary["images"]) == 8 and summary["seconds"] > 0
    cli(
        "synth",
        "--out",
        tmp_path / "cli",
        "--style",
        "real",
        "--seed",
        "4",
        "--images",
        "8",
        "--views-per-scene",
        "4",
        "--train-models",
        "1",
        "--test-models",
        "1",
        "--threads",
        "1",
    )
    files = _files(tmp_path / "py")
    assert files == _files(tmp_path / "cli") and len(files) > 8
    for f in files:
        if f.name == "synth.json":  # the manifest records the generation's wall time
            py, cli_manifest = (json.loads((tmp_path / d / f).read_text()) for d in ("py", "cli"))
            assert _timeless(py) == _timeless(cli_manifest)
        else:
            assert filecmp.cmp(tmp_path / "py" / f, tmp_path / "cli" / f, shallow=False), f
    color = dualpose.read_color(next((tmp_path / "py").rglob("*_color.png")))
    assert color.dtype.name == "uint8" and color.shape[2] == 3


def test_instance_styles_and_progress(tmp_path):
    calls = []
    summary = dualpose.synth(
        tmp_path / "ycb",
        style="ycb",
        images=6,
        views_per_scene=3,
        threads=1,
        progress=lambda label, done, total, message: calls.append((label, done, total)),
    )
    assert sum(summary["frames"]) == 6 and len(summary["objects"]) >= 2
    assert calls and calls[-1][1] == calls[-1][2] == 6 and calls[0][0] == "synth"
    # The generated objects are named and flagged by the dataset catalogue.
    catalogue = dualpose.DATASETS["ycb"]
    for o in summary["objects"]:
        assert catalogue["labels"][o["label"]] == o["name"]
        assert (o["label"] in catalogue["symmetric"]) == o["symmetric"]


def test_the_dataset_catalogue_names_every_family():
    catalogue = dualpose.DATASETS
    assert sorted(catalogue) == ["linemod", "nocs", "ycb"]
    assert list(catalogue["nocs"]["labels"].values()) == list(dualpose.CLASS_NAMES[1:])
    assert [catalogue["nocs"]["labels"][i] for i in catalogue["nocs"]["symmetric"]] == [
        "bottle",
        "bowl",
        "can",
    ]
    assert catalogue["nocs"]["level"] == "category" and catalogue["ycb"]["level"] == "instance"
    assert catalogue["linemod"]["symmetric"] == [10, 11]
    assert catalogue["nocs"]["cameras"]["real"] == [591.0125, 590.16775, 322.525, 244.11084]
    assert len(catalogue["ycb"]["labels"]) == 21


def test_bad_settings_are_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match="style"):
        dualpose.synth(tmp_path / "a", style="nocs", images=4)
    with pytest.raises(ValueError, match="test_fraction"):
        dualpose.synth(tmp_path / "b", images=4, test_fraction=1.5)
    with pytest.raises(ValueError, match="progress"):
        dualpose.synth(tmp_path / "c", images=4, progress="yes")
    with pytest.raises(TypeError):
        dualpose.synth(tmp_path / "d", images=4, imagez=3)
    dualpose.synth(tmp_path / "e", style="real", seed=1, **SMALL)
    with pytest.raises(FileExistsError, match="not empty"):
        dualpose.synth(tmp_path / "e", style="real", **SMALL)


def test_a_long_call_releases_the_gil(tmp_path):
    assert_releases_gil(dualpose.synth, tmp_path / "gil", style="real", **SMALL)


def test_the_objects_seed_keeps_the_objects_in_new_scenes(tmp_path):
    common = dict(style="ycb", images=4, views_per_scene=2, threads=1)
    a = dualpose.synth(tmp_path / "a", seed=1, objects_seed=3, **common)
    b = dualpose.synth(tmp_path / "b", seed=2, objects_seed=3, **common)
    assert a["objects"] == b["objects"]
    points = lambda root: sorted(p.read_bytes() for p in (root / "models").rglob("points.xyz"))
    assert points(tmp_path / "a") == points(tmp_path / "b")
    manifest = json.loads((tmp_path / "b" / "synth.json").read_text())
    assert manifest["config"]["seed"] == 2 and manifest["config"]["objects_seed"] == 3



def test_the_colours_seed_recolours_the_same_shapes(tmp_path):
    common = dict(style="ycb", images=4, views_per_scene=2, threads=1, seed=1)
    dualpose.synth(tmp_path / "a", **common)
    dualpose.synth(tmp_path / "b", colours_seed=4, **common)
    files = lambda root, pattern: sorted(p.read_bytes() for p in root.rglob(pattern))
    assert files(tmp_path / "a", "points.xyz") == files(tmp_path / "b", "points.xyz")
    assert files(tmp_path / "a", "*-depth.png") == files(tmp_path / "b", "*-depth.png")
    assert files(tmp_path / "a", "*-color.png") != files(tmp_path / "b", "*-color.png")
    manifest = json.loads((tmp_path / "b" / "synth.json").read_text())
    assert manifest["config"]["colours_seed"] == 4
    with pytest.raises(ValueError, match="colours_seed"):
        dualpose.synth(tmp_path / "c", style="real", images=4, colours_seed=4)
