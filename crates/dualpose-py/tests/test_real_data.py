"""docs/real-data.md against the generator: every documented path of the real datasets' trees
is found in a dataset `dualpose.synth` writes in the same style (`<...>` matches any name)."""

from __future__ import annotations

import re

import pytest

import dualpose
from conftest import REPO

# Where each documented tree's paths are looked for: (documented prefix, generated style).
ROOTS = [
    ("data/nocs/CAMERA/", "camera"),
    ("data/nocs/obj_models/train/", "camera"),
    ("data/nocs/segmentation_results/CAMERA25/", "camera"),
    ("data/nocs/Real/", "real"),
    ("data/nocs/obj_models/real_", "real"),
    ("data/nocs/segmentation_results/REAL275/", "real"),
    ("data/YCB_Video_Dataset/", "ycb"),
    ("data/Linemod_preprocessed/", "linemod"),
]
# Files of the official archives the generator does not write (the page says so).
NOT_GENERATED = {
    "data/YCB_Video_Dataset/train_data_list.txt",
    "data/YCB_Video_Dataset/YCB_Video_toolbox/results_PoseCNN_RSS2018/<keyframe>.mat",
}


def _documented_paths():
    text = (REPO / "docs" / "real-data.md").read_text()
    blocks = re.findall(r"```text\n(.*?)```", text, re.S)
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    roots = {}
    for style in ("camera", "real", "ycb", "linemod"):
        root = tmp_path_factory.mktemp(f"real-data-{style}") / style
        dualpose.synth(root, images=40, style=style, seed=1, views_per_scene=4)
        roots[style] = root
    return roots


def test_every_documented_path_is_what_the_generator_writes(generated):
    paths = _documented_paths()
    assert len(paths) > 30, "the page lists the trees"
    missing = []
    for path in paths:
        if path in NOT_GENERATED:
            continue
        prefix, style = next(((p, s) for p, s in ROOTS if path.startswith(p)), (None, None))
        assert prefix is not None, f"{path}: under no known dataset root"
        dataset_root = {"camera": "data/nocs/", "real": "data/nocs/"}.get(style)
        if dataset_root is None:
            dataset_root = prefix
        relative = re.sub(r"<[^>]+>", "*", path[len(dataset_root) :])
        if not any(generated[style].glob(relative)):
            missing.append(path)
    assert not missing, f"documented but not generated: {missing}"


def test_a_misplaced_path_would_be_found(generated):
    # The check can fail: a layout the generator does not write matches nothing.
    assert not any(generated["camera"].glob("CAMERA/train/*/*_colour.png"))
    assert not any(generated["linemod"].glob("data/*/color/*.png"))
