#!/usr/bin/env python3
"""Times the NOCS evaluation of a REAL275-sized folder of result pickles from Python against
`dualpose metrics` on the same folder (docs/benchmarks.md, "Python package").

    python scripts/python_metrics_bench.py --dualpose target/release/dualpose [--images 2750]

It writes the generated frames (those of `dualpose bench metrics`) one pickle per image into a
temporary folder, checks that both paths give the same report, then prints the median of
`--repeats` timed runs of each:
- `dualpose.score_results(folder)` in this process (reading, scoring, the report dict);
- the same with the JSON report and the curves PNG written, as the command writes them;
- `dualpose metrics --results folder --json ... --curves ...` as a subprocess (start included).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import dualpose


def median_seconds(repeats: int, run) -> float:
    run()  # warm-up: the page cache holds the files for every timed run
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dualpose", required=True, help="the dualpose binary (a release build)")
    parser.add_argument("--images", type=int, default=2750)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "results"
        folder.mkdir()
        start = time.perf_counter()
        frames = dualpose.generated_results(args.images, seed=7)
        for i, frame in enumerate(frames):
            dualpose.write_results(folder / f"results_{i:05d}.pkl", frame)
        written = time.perf_counter() - start
        cli_json, py_json = Path(tmp) / "cli.json", Path(tmp) / "py.json"
        curves = Path(tmp) / "curves.png"

        def command() -> None:
            subprocess.run(
                [
                    args.dualpose,
                    "metrics",
                    "--results",
                    str(folder),
                    "--json",
                    str(cli_json),
                    "--curves",
                    str(curves),
                ],
                check=True,
                stdout=subprocess.DEVNULL,
            )

        python = median_seconds(args.repeats, lambda: dualpose.score_results(folder))
        python_files = median_seconds(
            args.repeats, lambda: dualpose.score_results(folder, json=py_json, curves=curves)
        )
        cli = median_seconds(args.repeats, command)
        same = json.loads(cli_json.read_text()) == json.loads(py_json.read_text())
        gt = sum(len(f["gt_class_ids"]) for f in frames)
        predictions = sum(len(f["pred_class_ids"]) for f in frames)
        print(
            f"{args.images} result pickles ({gt} GT, {predictions} predictions), written in {written:.2f} s"
        )
        print(f"identical reports: {same}")
        print(f"dualpose.score_results:                     {python:.3f} s")
        print(f"dualpose.score_results + JSON + curves PNG: {python_files:.3f} s")
        print(f"dualpose metrics (subprocess):              {cli:.3f} s")
        if not same:
            raise SystemExit("the Python and command-line reports differ")


if __name__ == "__main__":
    main()
