#!/usr/bin/env bash
# The instance-level fidelity study (docs/evaluation.md, "Instance level"; issue points 3-5): on
# the instance-level embedded defaults (configs/synthetic-ycb.toml, configs/synthetic-linemod.toml),
# two seeds each, evaluated on their own test splits like scripts/loss_instance.sh.
#
# Variants:
#   full           the whole default schedule trained anew (first stage on the symmetric objects'
#                  canonicalised targets, second stage on model points)
#   model          only the second stage, on model points (iterative.loss_on = "model"),
#                  retrained on the first stage of the BASE run
#   observed       the same on the observed points (iterative.loss_on = "observed")
#   perturb        as `model`, with the first stage's estimates perturbed in training
#                  (iterative.perturb_degrees = 10, iterative.perturb_translation = 0.05)
#
#   scripts/instance_fidelity.sh                                  every style, variant and seed
#   STYLES=ycb VARIANTS=model SEEDS=0 scripts/instance_fidelity.sh   a subset
#
# Environment:
#   STYLES    ycb linemod (default both)
#   VARIANTS  full model observed perturb (default all)
#   SEEDS     0 1 (default both)
#   BASE      folder of the first-stage runs the second-stage variants start from: its
#             <style>-l2-seed<N> (default runs/loss-instance, as scripts/loss_instance.sh makes them)
#   OUT       folder of the runs (default runs/instance-fidelity)
#   DUALPOSE  the dualpose binary (default: built here with `cargo build --release -p dualpose`)
#
# Each run folder gets `train.seconds`, `train.peak-kib` and `eval/test/summary.{md,json}` (and
# `eval/test-last/` with the newest second-stage checkpoint where a best one was kept);
# finished steps are skipped on a rerun. Prepare the caches first when running several of these
# side by side (`dualpose prepare --config configs/synthetic-<style>.toml`). The table:
# `python3 scripts/loss_instance_table.py runs/instance-fidelity`.
set -euo pipefail
cd "$(dirname "$0")/.."

out=${OUT:-runs/instance-fidelity}
base=${BASE:-runs/loss-instance}
# shellcheck source=scripts/lib.sh
source scripts/lib.sh


# The `train` arguments of a variant.
variant_args() {
    case $1 in
        full) echo "" ;;
        model) echo "--second-stage --set iterative.loss_on=model" ;;
        observed) echo "--second-stage --set iterative.loss_on=observed" ;;
        perturb) echo "--second-stage --set iterative.loss_on=model --set iterative.perturb_degrees=10 --set iterative.perturb_translation=0.05" ;;
        *) echo "unknown variant $1" >&2; exit 2 ;;
    esac
}

# A second-stage variant starts from a copy of the base run's first stage.
copy_first_stage() {
    local from=$1 to=$2
    if [[ ! -d $from/checkpoints ]]; then
        echo "$from has no first stage: run scripts/loss_instance.sh (LOSSES=l2) first" >&2
        exit 1
    fi
    mkdir -p "$to"
    cp -r "$from/checkpoints" "$from/log.jsonl" "$to/"
}

for seed in ${SEEDS:-0 1}; do
    for style in ${STYLES:-ycb linemod}; do
        config=configs/synthetic-$style.toml
        for variant in ${VARIANTS:-full model observed perturb}; do
            run=$out/$style-$variant-seed$seed
            args=$(variant_args "$variant")
            if [[ ! -e $run/train.done ]]; then
                echo "+++ train $run"
                if [[ $variant != full && ! -d $run/checkpoints ]]; then
                    copy_first_stage "$base/$style-l2-seed$seed" "$run"
                fi
                mkdir -p "$run"
                t0=$(now)
                # shellcheck disable=SC2086
                /usr/bin/time -f %M -o "$run/train.peak-kib" \
                    "$DUALPOSE" train --config "$config" --out "$run" --resume \
                    --set "optim.seed=$seed" $args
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
            # The second stage's best checkpoint (by validation ADD(-S), where the split has a
            # validation set) is what the evaluation above applied; the newest beside it.
            if [[ -d $run/iterative/checkpoints/best && ! -e $run/eval/test-last/summary.json ]]; then
                echo "+++ eval $run (newest second-stage checkpoint)"
                "$DUALPOSE" eval --config "$config" --checkpoint "$run" --out "$run/eval/test-last" \
                    --iterative --set iterative.test_checkpoint=last
            fi
        done
    done
done
