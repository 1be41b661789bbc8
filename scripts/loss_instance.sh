#!/usr/bin/env bash
# The loss decision on the instance-level embedded defaults (docs/ablation.md, "The loss on the
# instance-level defaults"): configs/synthetic-ycb.toml and configs/synthetic-linemod.toml trained
# on their full schedules (first stage and second stage) under the official Huber loss and under
# the paper's L2, two seeds each, then evaluated on their own test splits (explicit, refined,
# iterative, refined+iterative; the refinement capped at 10 iterations as in docs/evaluation.md).
#
#   scripts/loss_instance.sh                      every style, loss and seed
#   STYLES=ycb LOSSES=l2 SEEDS=0 scripts/loss_instance.sh   a subset
#
# Environment:
#   STYLES    ycb linemod (default both)
#   LOSSES    huber l2 (default both)
#   SEEDS     0 1 (default both)
#   OUT       folder of the runs (default runs/loss-instance)
#   DUALPOSE  the dualpose binary (default: built here with `cargo build --release -p dualpose`)
#
# Each run folder gets `train.seconds` and `train.peak-kib` (wall clock and peak resident memory
# of the training command, from /usr/bin/time), and `eval/test/summary.{md,json}`. Finished steps
# are skipped on a rerun (a training run is marked by `train.done`, an evaluation by its
# `summary.json`). The table: `python3 scripts/loss_instance_table.py runs/loss-instance`.
set -euo pipefail
cd "$(dirname "$0")/.."

out=${OUT:-runs/loss-instance}
# shellcheck source=scripts/lib.sh
source scripts/lib.sh


for seed in ${SEEDS:-0 1}; do
    for style in ${STYLES:-ycb linemod}; do
        config=configs/synthetic-$style.toml
        for loss in ${LOSSES:-huber l2}; do
            run=$out/$style-$loss-seed$seed
            mkdir -p "$run"
            if [[ ! -e $run/train.done ]]; then
                echo "+++ train $run"
                t0=$(now)
                /usr/bin/time -f %M -o "$run/train.peak-kib" \
                    "$DUALPOSE" train --config "$config" --out "$run" --resume \
                    --set "optim.loss=$loss" --set "optim.seed=$seed"
                elapsed "$t0" >"$run/train.seconds"
                touch "$run/train.done"
            fi
            if [[ ! -e $run/eval/test/summary.json ]]; then
                echo "+++ eval $run"
                t0=$(now)
                "$DUALPOSE" eval --config "$config" --checkpoint "$run" --out "$run/eval/test" \
                    --refine --iterative --set refine.max_iters=10
                elapsed "$t0" >"$run/eval/test/seconds"
            fi
        done
    done
done
