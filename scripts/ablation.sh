#!/usr/bin/env bash
# The ablation study of docs/ablation.md: the paper's Table 1 in miniature on the embedded
# default (configs/synthetic.toml, with the official Huber loss as the study's base), every row
# trained on the same data with the same shortened schedule, two seeds per row and three for the full model, then evaluated on the generated test
# split (unseen instances), on a noisy copy of it and on a REAL-style test split.
#
#   scripts/ablation.sh                 every row, then the tables (what docs/ablation.md ran)
#   scripts/ablation.sh full l2_loss    only these rows (the tables cover what exists)
#
# Rows: full, no_implicit, early_fusion, late_fusion, reduce_avg, reduce_cat, l2_loss, and
# (run only when named) huber_delta_0.1, huber_delta_0.01 (the loss sweep of docs/ablation.md)
# and compact_cache (the compact cache form, docs/datasets.md).
#
# Environment:
#   STEPS     training steps of every row (default 4000; the base config trains 15000)
#   DECAY     steps between learning-rate halvings (default 800: STEPS / 5, as in the base)
#   SEEDS     train only these seeds of each row, e.g. "0" for a quick look (default: 0 1 2
#             for the full model, 0 1 for the others)
#   OUT       folder of the runs and tables (default runs/ablation)
#   DUALPOSE  the dualpose binary (default: built here with `cargo build --release -p dualpose`)
#   REFINE_IMAGES  test images evaluated with --refine (default 100)
#   EXTRA     0: only the test evaluation of each run, without the refinement and robustness
#             evaluations of the full, l2_loss and no_implicit rows (default 1)
#
# Needs python3 (3.11 or newer) for the tables (scripts/ablation_table.py, standard library).
# On 2 CPU cores the default takes about an hour (docs/ablation.md).
#
# The script can be interrupted and rerun: finished steps are skipped (a training run is marked
# by `train.done`, an evaluation by its `summary.json`), an interrupted training run resumes.
# Wall-clock seconds go next to each result (`train.seconds`, `<eval>/seconds`).
set -euo pipefail
cd "$(dirname "$0")/.."

steps=${STEPS:-4000}
decay=${DECAY:-800}
out=${OUT:-runs/ablation}
refine_images=${REFINE_IMAGES:-100}
extra_evals=${EXTRA:-1}
base=configs/synthetic.toml
noisy_root=data/ablation-noisy
real_root=data/ablation-real

# shellcheck source=scripts/lib.sh
source scripts/lib.sh

# name | training seeds | extra --set assignments of training (space separated)
rows=(
    "full|0 1 2|"
    "no_implicit|0 1|model.variant=no_implicit"
    "early_fusion|0 1|model.variant=early_fusion"
    "late_fusion|0 1|model.variant=late_fusion"
    "reduce_avg|0 1|model.reduce=avg"
    "reduce_cat|0 1|model.reduce=cat"
    "l2_loss|0 1|optim.loss=l2"
    "huber_delta_0.1|0 1|optim.huber_delta=0.1"
    "huber_delta_0.01|0 1|optim.huber_delta=0.01"
    "compact_cache|0 1|data.cache_form=compact data.cache_dir=data/synthetic-cache-compact"
)
# Rows run only when named on the command line.
extra_rows=" huber_delta_0.1 huber_delta_0.01 compact_cache "

selected=("$@")
wanted() {
    [[ ${#selected[@]} -eq 0 && $extra_rows != *" $1 "* ]] && return 0
    local s
    for s in "${selected[@]}"; do [[ $s == "$1" ]] && return 0; done
    return 1
}



# The robustness test splits: the same generator seed as the base data, so the noisy split
# holds the clean split's scenes with noise on depth and detections.
generate_test_splits() {
    if [[ ! -e $noisy_root/synth.json ]]; then
        "$DUALPOSE" synth --out "$noisy_root" --images 2000 --seed 0 \
            --depth-noise-mm 3 --depth-holes 0.05 --detection-noise
    fi
    if [[ ! -e $real_root/synth.json ]]; then
        "$DUALPOSE" synth --out "$real_root" --style real --images 2000 --seed 0
    fi
}

train_row() {
    local run=$1 seed=$2
    shift 2
    # The study's base is the official Huber loss (the rows of docs/ablation.md), whatever loss
    # the embedded default trains; a row's own assignments come after and win.
    local sets=(--set "optim.max_steps=$steps" --set "optim.lr_decay_steps=$decay"
        --set "optim.seed=$seed" --set "optim.loss=huber")
    local a
    for a in "$@"; do sets+=(--set "$a"); done
    mkdir -p "$run"
    timed "$run/train.done" "$run/train.seconds" \
        train --config "$base" "${sets[@]}" --out "$run" --resume
    touch "$run/train.done"
}

# eval NAME RUN [dualpose eval options]: into RUN/eval/NAME.
eval_run() {
    local name=$1 run=$2
    shift 2
    local dir=$run/eval/$name
    timed "$dir/summary.json" "$dir/seconds" \
        eval --config "$base" --checkpoint "$run" --out "$dir" "$@"
}

[[ $extra_evals == 0 ]] || generate_test_splits
for row in "${rows[@]}"; do
    IFS='|' read -r name seeds assignments <<<"$row"
    wanted "$name" || continue
    read -r -a extra <<<"$assignments"
    for seed in ${SEEDS:-$seeds}; do
        run=$out/$name-seed$seed
        train_row "$run" "$seed" "${extra[@]}"
        eval_run test "$run" --variants
        [[ $extra_evals == 0 ]] && continue
        case $name in
        full)
            eval_run "test-refine-$refine_images" "$run" --variants --refine --images "$refine_images"
            eval_run noisy "$run" --variants --set "data.root=$noisy_root"
            # The same noisy frames with the generator's ground-truth masks: depth noise alone.
            eval_run noisy-gt-masks "$run" --variants --gt-masks --set "data.root=$noisy_root"
            eval_run real "$run" --variants --set "data.root=$real_root" \
                --set data.test.style=real --set data.test.detections=segmentation_results/REAL275
            ;;
        l2_loss)
            # Refined under L2, the loss the checkpoint was trained with.
            eval_run "test-refine-$refine_images" "$run" --variants --refine --images "$refine_images"
            ;;
        no_implicit)
            # No refinement without the implicit decoder: the same images, explicit pose only.
            eval_run "test-refine-$refine_images" "$run" --variants --images "$refine_images"
            ;;
        esac
    done
done

python3 scripts/ablation_table.py "$out" --refine-images "$refine_images" >"$out/tables.md.part"
mv "$out/tables.md.part" "$out/tables.md"
cat "$out/tables.md"
