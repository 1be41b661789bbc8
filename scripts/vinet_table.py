"""The table of scripts/vinet_compare.sh: per split, DualPoseNet's explicit pose, VI-Net with its
own translation and size, and VI-Net's rotation on DualPoseNet's translation and size, mean and
half the range over the seeds.

    python3 scripts/vinet_table.py runs/vinet-compare
"""

import argparse
import json
import pathlib

METRICS = [
    ("iou50", "IoU50"),
    ("iou75", "IoU75"),
    ("deg5_cm2", "5°2cm"),
    ("deg5_cm5", "5°5cm"),
    ("deg10_cm2", "10°2cm"),
    ("deg10_cm5", "10°5cm"),
]
LABELS = {
    "explicit": "DualPoseNet (explicit)",
    "vinet": "VI-Net rotation, DualPoseNet t and s",
    "vinet-own": "VI-Net (its own t and s)",
}


def cell(values):
    if not values:
        return "–"
    mean = sum(values) / len(values)
    if len(values) == 1:
        return f"{mean:.1f}"
    return f"{mean:.1f} ± {(max(values) - min(values)) / 2:.1f}"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=pathlib.Path)
    args = parser.parse_args()
    runs = sorted(args.out.glob("dualposenet-seed*"))
    if not runs:
        raise SystemExit(f"{args.out}: no dualposenet-seed* runs")
    for split in ["test", "noisy", "real"]:
        rows = {}
        for run in runs:
            path = run / "eval" / split / "summary.json"
            if not path.is_file():
                continue
            for entry in json.loads(path.read_text()):
                rows.setdefault(entry["variant"], []).append(entry)
        for run in sorted(args.out.glob("vinet-seed*")):
            path = run / "eval" / split / "summary.json"
            if path.is_file():
                for entry in json.loads(path.read_text()):
                    rows.setdefault("vinet-own", []).append(entry)
        if not rows:
            continue
        seeds = max(len(v) for v in rows.values())
        print(f"\n{split} ({seeds} seed{'s' if seeds > 1 else ''})\n")
        print("| estimate | " + " | ".join(label for _, label in METRICS) + " |")
        print("|---|" + "---|" * len(METRICS))
        for variant, entries in rows.items():
            cells = [cell([e[key] for e in entries]) for key, _ in METRICS]
            print(f"| {LABELS.get(variant, variant)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
