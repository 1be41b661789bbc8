#!/usr/bin/env python3
"""The instance-level tables of docs/evaluation.md ("Instance level"): groups of runs of the
embedded defaults side by side, pooled and class-mean figures and the symmetric objects' rows.

    python3 scripts/instance_table.py [--eval NAME] LABEL=PATTERN ...

PATTERN is a glob of run folders with {style} for ycb or linemod, for example
    before=runs/loss-instance/{style}-l2-seed*  full=runs/instance-fidelity/{style}-full-seed*
NAME is the evaluation folder inside each run's eval/ (default test); PATTERN@NAME picks another
one for that group. Every cell is the mean
over the runs found +- half their range, as in scripts/loss_instance_table.py. Standard library
only.
"""

import json
import sys
from pathlib import Path

from loss_instance_table import VARIANTS, cell

# Per style: its title, the pooled and class-mean columns, and the symmetric objects' column.
COLUMNS = {
    "ycb": ("YCB-style keyframes",
            [("all", "adds_auc", "ADD-S AUC (all)"), ("all", "add_auc", "ADD(-S) AUC (all)"),
             ("all", "below_2cm", "< 2 cm (all)"), ("mean", "adds_auc", "ADD-S AUC (mean)"),
             ("mean", "add_auc", "ADD(-S) AUC (mean)"), ("mean", "below_2cm", "< 2 cm (mean)"),
             ("024_bowl", "adds_auc", "bowl ADD-S AUC"),
             ("061_foam_brick", "adds_auc", "foam brick ADD-S AUC")]),
    "linemod": ("LineMOD-style test frames",
                [("mean", "accuracy", "< 10 % d (mean)"), ("all", "accuracy", "< 10 % d (all)"),
                 ("mean", "adds_auc", "ADD-S AUC (mean)"), ("mean", "add_auc", "ADD(-S) AUC (mean)"),
                 ("10", "accuracy", "eggbox < 10 % d"), ("11", "accuracy", "glue < 10 % d")]),
}


def reports(pattern, style, evaluation):
    """Per run found: {variant: report.json}."""
    found = []
    for run in sorted(Path().glob(pattern.format(style=style))):
        folder = run / "eval" / evaluation
        if not (folder / "summary.json").is_file():
            continue
        found.append({v: json.loads((folder / v / "report.json").read_text())
                      for v in VARIANTS if (folder / v / "report.json").is_file()})
    return found


def table(style, groups, evaluation):
    title, columns = COLUMNS[style]
    lines = []
    for label, pattern in groups:
        pattern, _, own = pattern.partition("@")
        found = reports(pattern, style, own or evaluation)
        for variant in VARIANTS:
            picked = [r[variant] for r in found if variant in r]
            if not picked:
                continue
            cells = [cell([r[key][field] for r in picked
                           if key in r and r[key].get(field) is not None])
                     for key, field, _ in columns]
            lines.append(f"| {label} | {len(picked)} | {variant} | {' | '.join(cells)} |")
    if not lines:
        return ""
    header = "| runs | seeds | variant | " + " | ".join(name for *_, name in columns) + " |"
    rule = "|---" * (3 + len(columns)) + "|"
    return f"{title}:\n\n{header}\n{rule}\n" + "\n".join(lines) + "\n"


def main():
    args = sys.argv[1:]
    evaluation = "test"
    if len(args) >= 2 and args[0] == "--eval":
        evaluation, args = args[1], args[2:]
    groups = [a.split("=", 1) for a in args]
    if not groups or any(len(g) != 2 or "{style}" not in g[1] for g in groups):
        sys.exit("usage: instance_table.py [--eval NAME] LABEL=PATTERN ... (PATTERN with {style})")
    parts = [table(style, groups, evaluation) for style in COLUMNS]
    print("\n".join(p for p in parts if p))


if __name__ == "__main__":
    main()
