#!/usr/bin/env bash
# The instance-level defaults on four test splits (docs/evaluation.md, "Instance level on
# four splits"): their own test split, new scenes of the same objects (another scene seed, the
# same objects seed), other objects of the same kinds (another objects seed: reshaped and
# recoloured, in the training data's scenes) and the same objects recoloured (another colours
# seed: the same shapes, scenes and depth), made with `dualpose synth --objects-seed` and
# `--colours-seed`.
#
#   scripts/instance_splits.sh                         every style and seed
#   STYLES=ycb SEEDS=0 scripts/instance_splits.sh      a subset
#
# Environment:
#   STYLES    ycb linemod (default both)
#   SEEDS     0 1 (default both): optim.seed of the trained run
#   SETS      extra `--set` overrides for training, e.g. "model.object_input=heads"
#             (default none: today's defaults); "iterative.enabled=false optim.max_steps=10000"
#             trains the YCB-style first stage alone (the same steps as the default's first
#             stage; LineMOD-style: optim.max_steps=8000)
#   OUT       folder of the runs and the extra splits (default runs/instance-splits)
#   DUALPOSE  the dualpose binary (default: built here with `cargo build --release -p dualpose`)
#
# Each run folder `<style>-seed<N>` gets `eval/{own,scenes,objects,colours}/summary.{md,json}`
# (the explicit pose, and the second stage's where the run has one); finished steps are skipped
# on a rerun. The table:
#   python3 scripts/instance_table.py "own=runs/instance-splits/{style}-seed*@own" \
#     "new scenes=runs/instance-splits/{style}-seed*@scenes" \
#     "other objects=runs/instance-splits/{style}-seed*@objects" \
#     "recoloured=runs/instance-splits/{style}-seed*@colours"
set -euo pipefail
cd "$(dirname "$0")/.."

out=${OUT:-runs/instance-splits}
# Absolute: relative roots in a configuration are taken under data.root.
mkdir -p "$out"
out=$(cd "$out" && pwd)
# shellcheck source=scripts/lib.sh
source scripts/lib.sh

# The generator settings of a style's embedded default (configs/synthetic-<style>.toml).
synth_args() {
    case $1 in
        ycb) echo "--style ycb --images 1200 --views-per-scene 16" ;;
        linemod) echo "--style linemod --images 2000" ;;
        *) echo "unknown style $1" >&2; exit 2 ;;
    esac
}

sets=()
for s in ${SETS:-}; do sets+=(--set "$s"); done

for style in ${STYLES:-ycb linemod}; do
    config=configs/synthetic-$style.toml
    data=$out/$style-data
    common=(--config "$config" --set "data.root=$data" --set "data.cache_dir=$out/$style-cache")
    # The extra splits: new scenes (scene seed 2, objects seed 0 as the default's) and other
    # objects (the default's scene seed 0, objects seed 1).
    # shellcheck disable=SC2046
    timed "$out/$style-scenes/synth.json" "$out/$style-scenes.seconds" \
        synth --out "$out/$style-scenes" $(synth_args "$style") --seed 2 --objects-seed 0
    # shellcheck disable=SC2046
    timed "$out/$style-objects/synth.json" "$out/$style-objects.seconds" \
        synth --out "$out/$style-objects" $(synth_args "$style") --seed 0 --objects-seed 1
    # Recoloured objects: the default's shapes and scenes, other colours (colours seed 1).
    # shellcheck disable=SC2046
    timed "$out/$style-colours/synth.json" "$out/$style-colours.seconds" \
        synth --out "$out/$style-colours" $(synth_args "$style") --seed 0 --colours-seed 1
    for seed in ${SEEDS:-0 1}; do
        run=$out/$style-seed$seed
        timed "$run/train.seconds" "$run/train.seconds" \
            train "${common[@]}" --set "optim.seed=$seed" "${sets[@]}" --out "$run"
        for split in own scenes objects colours; do
            case $split in
                own) root=$data ;;
                *) root=$out/$style-$split ;;
            esac
            # The second stage where the run trained one (SETS may turn it off).
            second=()
            [ -d "$run/iterative" ] && second=(--iterative)
            timed "$run/eval/$split/summary.json" "$run/eval/$split.seconds" \
                eval "${common[@]}" --set "data.test.root=$root" --checkpoint "$run" \
                "${second[@]}" --out "$run/eval/$split"
        done
    done
done
