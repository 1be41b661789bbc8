#!/usr/bin/env python3
"""The tables of docs/ablation.md from the runs of scripts/ablation.sh (standard library only).

Reads OUT/<row>-seed<k>/eval/<name>/summary.json (written by `dualpose eval`), the run's
log.jsonl (final validation loss) and the wall-clock files of the script, and prints Markdown:
every cell is the mean over the row's seeds +- the spread, half the range (max - min) / 2, so
that mean +- spread covers every seed. A row with one seed has no spread.
"""

import argparse
import json
import math
import re
import sys
from pathlib import Path

try:
    import tomllib
except ImportError:  # Python < 3.11
    tomllib = None

ROWS = [
    ("full", "DualPoseNet (full: Spherical Fusion, max, Huber, Ψ_im)"),
    ("no_implicit", "no implicit decoder (no Ψ_im)"),
    ("early_fusion", "SCNN-EarlyFusion"),
    ("late_fusion", "SCNN-LateFusion"),
    ("reduce_avg", "fusion reduction avg"),
    ("reduce_cat", "fusion reduction cat"),
    ("l2_loss", "the paper's L2 loss"),
    ("huber_delta_0.1", "Huber, delta 0.1"),
    ("huber_delta_0.01", "Huber, delta 0.01"),
    ("compact_cache", "the compact cache form"),
]
CELLS = [
    ("iou50", "IoU50"),
    ("iou75", "IoU75"),
    ("deg5_cm2", "5°2cm"),
    ("deg5_cm5", "5°5cm"),
    ("deg10_cm2", "10°2cm"),
    ("deg10_cm5", "10°5cm"),
    ("combined_iou50_10deg_20pct", "IoU50 10° 20 %"),
]


def fail(message):
    print(f"ablation_table.py: {message}", file=sys.stderr)
    sys.exit(1)


def read_json(path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        fail(f"{path}: {e}")


def runs_of(out, row):
    """The run folders of a row, by seed."""
    pattern = re.compile(rf"^{re.escape(row)}-seed(\d+)$")
    found = []
    for d in sorted(out.iterdir()) if out.is_dir() else []:
        m = pattern.match(d.name)
        if m and d.is_dir():
            found.append((int(m.group(1)), d))
    return sorted(found)


def variant_cells(run, eval_name, variant):
    """The headline figures of one variant of one evaluation, or None when missing."""
    path = run / "eval" / eval_name / "summary.json"
    if not path.is_file():
        return None
    for entry in read_json(path):
        if entry.get("variant") == variant:
            return entry
    return None


def logged(run, key):
    """Every logged value of `key` in the run's log.jsonl, in step order."""
    path = run / "log.jsonl"
    values = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                record = json.loads(line)
            except ValueError:
                fail(f"{path}: a line is not JSON: {line[:80]!r}")
            if record.get(key) is not None:
                values.append(record[key])
    return values


def final_val_loss(run):
    values = logged(run, "val_loss")
    return values[-1] if values else None


def final_train_loss_exp(run, last=10):
    """The explicit-pose training loss averaged over the last `last` logged steps."""
    values = logged(run, "loss_exp")[-last:]
    return sum(values) / len(values) if values else None


def median_samples_per_s(run):
    values = sorted(logged(run, "samples_per_s"))
    return values[len(values) // 2] if values else None


def schedule(run):
    """The training schedule of a run, from the resolved config.toml the trainer wrote."""
    path = run / "config.toml"
    if tomllib is None:
        fail("reading the runs' config.toml needs Python 3.11 or newer (tomllib)")
    try:
        config = tomllib.loads(path.read_text())
    except (OSError, ValueError) as e:
        fail(f"{path}: {e}")
    optim = config.get("optim", {})
    data = config.get("data", {})
    return (
        ("optim.max_steps", optim.get("max_steps")),
        ("optim.lr", optim.get("lr")),
        ("optim.lr_decay_steps", optim.get("lr_decay_steps")),
        ("optim.lr_floor", optim.get("lr_floor")),
        ("data.batch_size", data.get("batch_size")),
        ("data.root", data.get("root")),
    )


def common_schedule(out):
    """The one schedule every run shares; a run trained differently is an error, since its row
    could not be compared with the others."""
    schedules = {}
    for key, _ in ROWS:
        for _, run in runs_of(out, key):
            schedules.setdefault(schedule(run), []).append(run.name)
    if not schedules:
        fail(f"{out} holds no run folders named <row>-seed<k>")
    if len(schedules) > 1:
        described = "; ".join(
            f"{', '.join(runs)}: " + ", ".join(f"{k}={v}" for k, v in sched)
            for sched, runs in schedules.items()
        )
        fail(f"the runs were trained with different schedules ({described})")
    return dict(next(iter(schedules)))


def seconds(path):
    try:
        return float(path.read_text().strip())
    except (OSError, ValueError):
        return None


def stat(values, digits=1, scale=1.0):
    values = [v * scale for v in values if v is not None and math.isfinite(v)]
    if not values:
        return "–"
    mean = sum(values) / len(values)
    text = f"{mean:.{digits}f}"
    if float(text) == 0:
        text = text.lstrip("-")  # no "-0.0"
    if len(values) == 1:
        return text
    spread = (max(values) - min(values)) / 2
    return f"{text} ± {spread:.{digits}f}"


def table(out, rows, eval_name, variant, extra_columns=True):
    header = "| row | seeds | " + " | ".join(c for _, c in CELLS)
    rule = "|---|---|" + "---|" * len(CELLS)
    if extra_columns:
        header += (
            " | val loss (×1000) | train loss_exp (×1000) | train wall-clock (min)"
            " | samples/s"
        )
        rule += "---|---|---|---|"
    lines = [header + " |", rule]
    for key, label in rows:
        runs = runs_of(out, key)
        found = [(seed, run, variant_cells(run, eval_name, variant)) for seed, run in runs]
        found = [(seed, run, cells) for seed, run, cells in found if cells is not None]
        if not found:
            continue
        seeds = ",".join(str(seed) for seed, _, _ in found)
        cells = [stat([c[k] for _, _, c in found]) for k, _ in CELLS]
        line = f"| {label} | {seeds} | " + " | ".join(cells)
        if extra_columns:
            losses = [final_val_loss(run) for _, run, _ in found]
            explicit = [final_train_loss_exp(run) for _, run, _ in found]
            walls = [seconds(run / "train.seconds") for _, run, _ in found]
            line += (
                f" | {stat(losses, 2, 1000.0)} | {stat(explicit, 2, 1000.0)}"
                f" | {stat(walls, 1, 1 / 60)}"
                f" | {stat([median_samples_per_s(run) for _, run, _ in found], 0)}"
            )
        lines.append(line + " |")
    return "\n".join(lines)


def paired(out, row, comparisons):
    """Per-seed differences of two evaluations of the same run (the same network), as mean +-
    spread over the row's seeds: what a change of test data or of decoding does, without the
    seed-to-seed noise of training."""
    header = "| difference | seeds | " + " | ".join(c for _, c in CELLS) + " |"
    lines = [header, "|---|---|" + "---|" * len(CELLS)]
    for label, (eval_a, variant_a), (eval_b, variant_b) in comparisons:
        diffs = []
        seeds = []
        for seed, run in runs_of(out, row):
            a = variant_cells(run, eval_a, variant_a)
            b = variant_cells(run, eval_b, variant_b)
            if a is not None and b is not None:
                seeds.append(str(seed))
                diffs.append({k: a[k] - b[k] for k, _ in CELLS})
        if diffs:
            cells = [stat([d[k] for d in diffs]) for k, _ in CELLS]
            lines.append(f"| {label} | {','.join(seeds)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def per_seed(out):
    """Every run and evaluation, one line each (the raw numbers behind the means)."""
    lines = [
        "| run | evaluation | variant | " + " | ".join(c for _, c in CELLS) + " | eval s |",
        "|---|---|---|" + "---|" * len(CELLS) + "---|",
    ]
    for key, _ in ROWS:
        for _, run in runs_of(out, key):
            evals = sorted(p for p in (run / "eval").glob("*/summary.json"))
            for path in evals:
                name = path.parent.name
                wall = seconds(path.parent / "seconds")
                for entry in read_json(path):
                    cells = " | ".join(f"{entry[k]:.1f}" for k, _ in CELLS)
                    wall_text = "–" if wall is None else f"{wall:.0f}"
                    lines.append(
                        f"| {run.name} | {name} | {entry['variant']} | {cells} | {wall_text} |"
                    )
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="the OUT folder of scripts/ablation.sh")
    parser.add_argument("--refine-images", type=int, default=100)
    args = parser.parse_args()
    if not args.out.is_dir():
        fail(f"{args.out} is not a folder (run scripts/ablation.sh first)")
    shared = common_schedule(args.out)
    steps = shared["optim.max_steps"]
    refine = f"test-refine-{args.refine_images}"
    full = [r for r in ROWS if r[0] == "full"]
    sections = [
        (
            f"Explicit pose, all test images ({steps} training steps per run, the learning rate "
            f"halved every {shared['optim.lr_decay_steps']})",
            table(args.out, ROWS, "test", "explicit"),
        ),
        (
            "Implicit pose (Umeyama on Ψ_im's canonical coordinates), all test images",
            table(args.out, ROWS, "test", "implicit", extra_columns=False),
        ),
        (
            f"Refinement, the first {args.refine_images} test images: explicit",
            table(args.out, [r for r in ROWS if r[0] in ("full", "no_implicit", "l2_loss")],
                  refine, "explicit", extra_columns=False),
        ),
        (
            f"Refinement, the first {args.refine_images} test images: refined",
            table(args.out, [r for r in ROWS if r[0] in ("full", "l2_loss")], refine, "refined",
                  extra_columns=False),
        ),
        (
            "Robustness, full model, explicit pose: noisy copy of the test split",
            table(args.out, full, "noisy", "explicit", extra_columns=False),
        ),
        (
            "Robustness, full model, implicit pose: noisy copy of the test split",
            table(args.out, full, "noisy", "implicit", extra_columns=False),
        ),
        (
            "Robustness, full model, explicit pose: noisy copy, ground-truth masks (depth noise only)",
            table(args.out, full, "noisy-gt-masks", "explicit", extra_columns=False),
        ),
        (
            "Robustness, full model, explicit pose: REAL-style test split",
            table(args.out, full, "real", "explicit", extra_columns=False),
        ),
        (
            "Robustness, full model, implicit pose: REAL-style test split",
            table(args.out, full, "real", "implicit", extra_columns=False),
        ),
        (
            "Paired differences, full model (the same network on both sides, per seed)",
            paired(args.out, "full", [
                ("refined − explicit (first images)", (refine, "refined"), (refine, "explicit")),
                ("implicit − explicit (all test images)", ("test", "implicit"), ("test", "explicit")),
                ("noisy − clean, explicit", ("noisy", "explicit"), ("test", "explicit")),
                ("noisy with ground-truth masks − clean, explicit", ("noisy-gt-masks", "explicit"),
                 ("test", "explicit")),
                ("REAL-style − CAMERA-style, explicit", ("real", "explicit"), ("test", "explicit")),
            ]),
        ),
        (
            "Paired differences, L2 loss (the same network on both sides, per seed)",
            paired(args.out, "l2_loss", [
                ("refined − explicit (first images)", (refine, "refined"), (refine, "explicit")),
                ("implicit − explicit (all test images)", ("test", "implicit"), ("test", "explicit")),
            ]),
        ),
        ("Every run and evaluation", per_seed(args.out)),
    ]
    for title, body in sections:
        if body.count("\n") >= 2:  # a header, its rule and at least one row
            print(f"### {title}\n\n{body}\n")


if __name__ == "__main__":
    main()
