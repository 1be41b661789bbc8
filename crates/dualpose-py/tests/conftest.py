"""Shared fixtures: the `dualpose` binary the package is compared with, generated result folders
and a tiny trained run (the shared tests/fixtures/configs/tiny-real.toml)."""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest

import dualpose

REPO = Path(__file__).resolve().parents[3]


def _binary() -> Path:
    given = os.environ.get("DUALPOSE_BIN")
    if given:
        path = Path(given)
        if not path.is_file():
            raise RuntimeError(f"DUALPOSE_BIN={given}: no such file")
        return path
    targets = [os.environ.get("CARGO_TARGET_DIR"), str(REPO / "target")]
    for target in filter(None, targets):
        for profile in ("debug", "release"):
            path = Path(target) / profile / "dualpose"
            if path.is_file():
                return path
    found = shutil.which("dualpose")
    if found:
        return Path(found)
    raise RuntimeError(
        "the dualpose binary was not found: build it (cargo build -p dualpose) or set DUALPOSE_BIN"
    )


@pytest.fixture(scope="session")
def cli():
    """Runs the `dualpose` binary with arguments; returns its stdout, failing on an error."""
    binary = _binary()

    def run(*args: str) -> str:
        done = subprocess.run(
            [str(binary), *map(str, args)], capture_output=True, text=True, check=False
        )
        if done.returncode != 0:
            raise AssertionError(
                f"dualpose {' '.join(map(str, args))}:\n{done.stdout}\n{done.stderr}"
            )
        return done.stdout

    return run


@pytest.fixture(scope="session")
def generated_folder(tmp_path_factory) -> Path:
    """40 generated REAL275-like result pickles, one per image."""
    folder = tmp_path_factory.mktemp("generated-results")
    for i, frame in enumerate(dualpose.generated_results(40, seed=3)):
        dualpose.write_results(folder / f"results_{i:04d}.pkl", frame)
    return folder


@pytest.fixture(scope="session")
def fixture_folder() -> Path:
    """The committed result pickles with the reference evaluator's values."""
    return REPO / "tests" / "fixtures" / "results"


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory, cli):
    """A run folder trained for 6 steps on 40 generated REAL-style images, and its data root."""
    folder = tmp_path_factory.mktemp("tiny-run")
    text = (REPO / "tests" / "fixtures" / "configs" / "tiny-real.toml").read_text()
    config = folder / "train.toml"
    config.write_text(text.replace("@DIR@", str(folder)))
    run = folder / "run"
    cli("train", "--config", config, "--out", run)
    return run, folder / "data"


# The tiny VI-Net of crates/dualpose-train/tests/vinet.rs (both of its stages): its `--set`
# overrides of tiny-real.toml.
TINY_VINET = [
    line.strip()
    for line in (REPO / "tests" / "fixtures" / "configs" / "tiny-vinet.sets").read_text().splitlines()
    if line.strip() and not line.startswith("#")
]


@pytest.fixture(scope="session")
def tiny_vinet_run(tiny_run, tmp_path_factory, cli):
    """A VI-Net run (rotation, then translation and size in its `ts` folder) trained briefly on
    the tiny run's data."""
    _, data = tiny_run
    folder = tmp_path_factory.mktemp("tiny-vinet")
    text = (REPO / "tests" / "fixtures" / "configs" / "tiny-real.toml").read_text()
    config = folder / "vinet.toml"
    config.write_text(text.replace("@DIR@", str(data.parent)))
    run = folder / "vinet"
    sets = [arg for s in TINY_VINET for arg in ("--set", s)]
    cli("train", "--config", config, "--out", run, *sets)
    return run


@pytest.fixture(scope="session")
def tiny_iterative_run(tmp_path_factory, cli):
    """A YCB-style run of DualPoseNet (Iterative), both stages, trained for 9 steps; its data
    under the run's parent folder."""
    folder = tmp_path_factory.mktemp("tiny-ycb")
    config = folder / "train.toml"
    shared = REPO / "tests" / "fixtures" / "configs" / "tiny-ycb-iterative.toml"
    text = shared.read_text().replace("@DIR@", str(folder)).replace("@MAX_STEPS@", "9")
    config.write_text(text)
    run = folder / "run"
    cli("train", "--config", config, "--out", run)
    return run


def assert_releases_gil(target, *args, **kwargs) -> None:
    """Runs `target(*args, **kwargs)` in a thread while this one keeps ticking: held, the GIL
    would stop the ticks for the whole call."""
    ticks = []
    worker = threading.Thread(target=target, args=args, kwargs=kwargs)
    start = time.perf_counter()
    worker.start()
    while worker.is_alive():
        ticks.append(time.perf_counter())
        time.sleep(0.001)
    duration = time.perf_counter() - start
    gaps = [b - a for a, b in zip(ticks, ticks[1:])]
    assert duration > 0.2, "the call is too short to tell"
    assert max(gaps) < duration / 4, (max(gaps), duration)
