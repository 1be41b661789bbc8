#!/usr/bin/env python3
"""The table of scripts/loss_instance.sh: the instance-level embedded defaults trained under
the official Huber loss and under the paper's L2, per style, loss and variant.

    python3 scripts/loss_instance_table.py runs/loss-instance [--eval NAME]

NAME is the evaluation folder inside each run's eval/ (default test, the one
scripts/loss_instance.sh writes).

Every cell is the mean over the seeds found +- the spread, half the range (max - min) / 2, as
in scripts/ablation_table.py; a single seed shows its value alone. YCB-style rows show ADD-S AUC,
ADD(-S) AUC and ADD-S < 2 cm, LineMOD-style rows ADD(-S) < 10 % d, ADD-S AUC and ADD(-S) AUC,
each the mean over objects (the figure every summary.json holds; the pooled figures, where the
summary has them under "all", follow in their own table). Standard library only.
"""

import json
import sys
from pathlib import Path

STYLES = {
    "ycb": ("YCB-style keyframes", ["adds_auc", "add_auc", "below_2cm"],
            ["ADD-S AUC", "ADD(-S) AUC", "ADD-S < 2 cm"]),
    "linemod": ("LineMOD-style test frames", ["accuracy", "adds_auc", "add_auc"],
                ["ADD(-S) < 10 % d", "ADD-S AUC", "ADD(-S) AUC"]),
}
LOSSES = {"huber": "Huber, δ = 1 (official)", "l2": "L2 (the paper's equations)"}
VARIANTS = ["explicit", "refined", "iterative", "refined+iterative"]


def cell(values):
    if not values:
        return "—"
    mean = sum(values) / len(values)
    if len(values) == 1:
        return f"{mean:.1f}"
    return f"{mean:.1f} ± {(max(values) - min(values)) / 2:.1f}"


def runs(root, style, loss, evaluation="test"):
    """(seed, summary rows by variant, train seconds, peak MiB) of every finished run."""
    found = []
    for run in sorted(root.glob(f"{style}-{loss}-seed*")):
        summary = run / "eval" / evaluation / "summary.json"
        if not summary.is_file():
            continue
        rows = {r["variant"]: r for r in json.loads(summary.read_text())}
        seconds = run / "train.seconds"
        peak = run / "train.peak-kib"
        found.append((
            run.name.rsplit("seed", 1)[1],
            rows,
            float(seconds.read_text()) if seconds.is_file() else None,
            int(peak.read_text().split()[-1]) / 1024 if peak.is_file() else None,
        ))
    return found


def table(root, pooled, evaluation):
    out = []
    for style, (title, keys, names) in STYLES.items():
        header = f"| loss | seeds | variant | {' | '.join(names)} |"
        lines = []
        for loss, loss_name in LOSSES.items():
            found = runs(root, style, loss, evaluation)
            if not found:
                continue
            for variant in VARIANTS:
                picked = [(seed, rows[variant]) for seed, rows, *_ in found if variant in rows]
                if pooled:
                    picked = [(seed, r["all"]) for seed, r in picked if "all" in r]
                if not picked:
                    continue
                seeds = ",".join(seed for seed, _ in picked)
                picked = [r for _, r in picked]
                cells = [cell([r[k] for r in picked if r.get(k) is not None]) for k in keys]
                lines.append(f"| {loss_name} | {seeds} | {variant} | {' | '.join(cells)} |")
        if lines:
            which = "all instances pooled" if pooled else "means over objects"
            out.append(f"{title} ({which}):\n\n{header}\n|---|---|---|---|---|---|\n"
                       + "\n".join(lines) + "\n")
    return "\n".join(out)


def costs(root):
    lines = []
    for style in STYLES:
        for loss in LOSSES:
            for seed, _, seconds, peak in runs(root, style, loss):
                s = f"{seconds / 60:.1f} min" if seconds is not None else "—"
                p = f"{peak:.0f} MiB" if peak is not None else "—"
                lines.append(f"| {style} | {loss} | {seed} | {s} | {p} |")
    if not lines:
        return ""
    return ("Training commands (wall clock, peak resident memory):\n\n"
            "| style | loss | seed | time | peak RSS |\n|---|---|---|---|---|\n"
            + "\n".join(lines) + "\n")


def main():
    args = sys.argv[1:]
    evaluation = "test"
    if len(args) == 3 and args[1] == "--eval":
        evaluation = args[2]
        args = args[:1]
    if len(args) != 1:
        sys.exit("usage: loss_instance_table.py RUNS_FOLDER [--eval NAME]")
    root = Path(args[0])
    if not root.is_dir():
        sys.exit(f"{root}: not a folder")
    parts = [table(root, False, evaluation), table(root, True, evaluation), costs(root)]
    print("\n".join(p for p in parts if p))


if __name__ == "__main__":
    main()
