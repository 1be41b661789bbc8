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


def node_times(model: Path, feed: dict, folder: Path) -> tuple:
    """Milliseconds of one profiled optimised run's nodes, by part of the network (the prefix
    of the node names the export gives) and by operator type."""
    s = session(model, ort.GraphOptimizationLevel.ORT_ENABLE_ALL, folder / "profile")
    s.run(None, feed)
    s.run(None, feed)
    events = json.loads(Path(s.end_profiling()).read_text())
    # The last run's node events only.
    runs = [e for e in events if e.get("name") == "model_run"]
    last = runs[-1]
    window = (last["ts"], last["ts"] + last["dur"])
    by_part: Counter = Counter()
    by_op: Counter = Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            if window[0] <= e["ts"] <= window[1]:
                name = e["name"].removeprefix("fused ")
                part = name.split("/")[0] if "/" in name else "other"
                by_part[part] += e["dur"] / 1e3
                by_op[e["args"]["op_name"]] += e["dur"] / 1e3
    return by_part, by_op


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
        burn_rows = json.loads(burn_json.read_text())["rows"]
        burn = {r["batch"]: r["ms"] for r in burn_rows}
        burn_parts = {r["batch"]: r["parts"] for r in burn_rows}
        burn_products = {r["batch"]: r["products_ms"] for r in burn_rows}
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
            profiles[batch] = node_times(model, feed, folder)
    print(f"onnxruntime {ort.__version__}, {os.cpu_count()} logical CPUs, median of {args.iters}")
    print("| batch | dualpose (flex) ms | onnxruntime, optimisations off, ms | onnxruntime, default (all optimisations), ms | flex / onnxruntime default |")
    print("|---|---|---|---|---|")
    for batch, b, off, on in rows:
        print(f"| {batch} | {b:.1f} | {off:.1f} | {on:.1f} | {b / on:.2f} |")
    parts = ["spherical", "aggregation", "explicit", "implicit"]
    print()
    print("| batch | part | dualpose (flex), timed alone, ms | onnxruntime (default), node time, ms |")
    print("|---|---|---|---|")
    for batch, (by_part, by_op) in profiles.items():
        for part in parts + ["other"] * ("other" in by_part):
            own = burn_parts[batch].get(part)
            own = "" if own is None else f"{own:.2f}"
            print(f"| {batch} | {part} | {own} | {by_part.get(part, 0.0):.2f} |")
        ops = ", ".join(f"{op} {ms:.1f}" for op, ms in by_op.most_common(5))
        print(f"| {batch} | onnxruntime by operator (ms) | | {ops} |")
    print()
    for batch, p in burn_products.items():
        print(
            f"flex, batch {batch}, products alone: first aggregation FC {p['aggregation_fc']:.2f} ms; "
            f"implicit first hidden layer {p['implicit_rank3']:.2f} ms (rank 3), "
            f"{p['implicit_rank2']:.2f} ms (rank 2)"
        )


if __name__ == "__main__":
    main()
