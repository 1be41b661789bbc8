#!/usr/bin/env python3
"""The paper DualPoseNet's forward latency in dualpose (Burn, flex) and in onnxruntime on the
exported graph, side by side in one run on one machine (docs/benchmarks.md, "ONNX").

    python3 scripts/onnx_latency.py [--dualpose target/release/dualpose] [--batches 1,8]

Needs `pip install onnxruntime numpy`. Both sides run the whole network (the explicit decoder,
the feature and the implicit decoder on the configuration's 1,024 points) on random inputs of the
same ranges, every output read back, the median of `--iters` runs after a warm-up; both use the
machine's cores (Burn's rayon pool, onnxruntime's intra-op pool). Then one profiled onnxruntime
run per batch size says where its time goes, by operator type. Run it while nothing else runs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import onnxruntime as ort

REPO = Path(__file__).resolve().parents[1]


def binary(given: str | None) -> str:
    if given:
        return given
    target = os.environ.get("CARGO_TARGET_DIR", str(REPO / "target"))
    path = Path(target) / "release" / "dualpose"
    if not path.is_file():
        raise SystemExit(f"{path}: build it first (cargo build --release -p dualpose) or pass --dualpose")
    return str(path)


def inputs(session: ort.InferenceSession, batch: int, rng: np.random.Generator) -> dict:
    """Random inputs in the ranges of `dualpose bench forward`."""
    ranges = {"dis": (0.0, 0.2), "rgb": (-0.5, 0.5), "points": (-0.1, 0.1)}
    feed = {}
    for i in session.get_inputs():
        shape = [batch if d == "batch" else (1024 if isinstance(d, str) else d) for d in i.shape]
        low, high = ranges[i.name]
        feed[i.name] = rng.uniform(low, high, shape).astype(np.float32)
    return feed


def median_ms(session: ort.InferenceSession, feed: dict, iters: int) -> float:
    session.run(None, feed)
    times = []
    for _ in range(iters):
        start = time.perf_counter()
        session.run(None, feed)
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def session(model: Path, level: ort.GraphOptimizationLevel, profile: Path | None = None):
    options = ort.SessionOptions()
    options.graph_optimization_level = level
    if profile is not None:
        options.enable_profiling = True
        options.profile_file_prefix = str(profile)
    return ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])


def time_by_operator(model: Path, feed: dict, folder: Path) -> list:
    """(operator type, share of the run's node time) of one profiled optimised run."""
    s = session(model, ort.GraphOptimizationLevel.ORT_ENABLE_ALL, folder / "profile")
    s.run(None, feed)
    s.run(None, feed)
    events = json.loads(Path(s.end_profiling()).read_text())
    # The last run's node events only.
    runs = [e for e in events if e.get("name") == "model_run"]
    last = runs[-1]
    window = (last["ts"], last["ts"] + last["dur"])
    by_op: Counter = Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            if window[0] <= e["ts"] <= window[1]:
                by_op[e["args"]["op_name"]] += e["dur"]
    total = sum(by_op.values()) or 1
    return [(op, d / total) for op, d in by_op.most_common(6)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dualpose")
    parser.add_argument("--batches", default="1,8")
    parser.add_argument("--iters", type=int, default=10)
    args = parser.parse_args()
    exe = binary(args.dualpose)
    batches = [int(b) for b in args.batches.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        model = folder / "paper.onnx"
        subprocess.run(
            [exe, "export", "--format", "onnx", "--untrained", "dualposenet:paper", "--out", model],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        burn_json = folder / "burn.json"
        subprocess.run(
            [exe, "bench", "forward", "--config", "paper", "--batches", args.batches,
             "--iters", str(args.iters), "--json", burn_json],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        burn = {r["batch"]: r["ms"] for r in json.loads(burn_json.read_text())["rows"]}
        rng = np.random.default_rng(0)
        levels = {
            "disabled": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
            "default": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
        }
        sessions = {name: session(model, level) for name, level in levels.items()}
        rows, profiles = [], {}
        for batch in batches:
            feed = inputs(sessions["default"], batch, rng)
            ort_ms = {name: median_ms(s, feed, args.iters) for name, s in sessions.items()}
            rows.append((batch, burn[batch], ort_ms["disabled"], ort_ms["default"]))
            profiles[batch] = time_by_operator(model, feed, folder)
    print(f"onnxruntime {ort.__version__}, {os.cpu_count()} logical CPUs, median of {args.iters}")
    print("| batch | dualpose (flex) ms | onnxruntime, optimisations off, ms | onnxruntime, default (all optimisations), ms | flex / onnxruntime default |")
    print("|---|---|---|---|---|")
    for batch, b, off, on in rows:
        print(f"| {batch} | {b:.1f} | {off:.1f} | {on:.1f} | {b / on:.2f} |")
    for batch, shares in profiles.items():
        text = ", ".join(f"{op} {100 * share:.0f}%" for op, share in shares)
        print(f"onnxruntime (default) at batch {batch}, node time by operator: {text}")


if __name__ == "__main__":
    main()
