#!/usr/bin/env bash
# VI-Net against DualPoseNet on the same generated data (docs/evaluation.md, "VI-Net against
# DualPoseNet"): for each seed, the embedded DualPoseNet default (configs/synthetic.toml) and the
# embedded VI-Net default (configs/synthetic-vinet.toml, both of its networks) are trained, then
# the VI-Net run is evaluated on its own (its translation and size, then its rotation) and the
# DualPoseNet run with the VI-Net run's rotation beside its own explicit pose (`dualpose eval
# --vinet`: VI-Net's rotation on DualPoseNet's translation and size) on the default test split, on a noisy
# split (3 mm depth noise, 5 % depth holes, noisy detections) and on a REAL-style split (the
# splits of scripts/ablation.sh). scripts/vinet_table.py turns the run folders into the table.
#
#   DUALPOSE=target/release/dualpose SEEDS="0 1" scripts/vinet_compare.sh
#
# Runs already trained or evaluated are kept (a rerun continues where it stopped).
set -euo pipefail
cd "$(dirname "$0")/.."

out=${OUT:-runs/vinet-compare}
noisy_root=data/ablation-noisy
real_root=data/ablation-real

# shellcheck source=scripts/lib.sh
source scripts/lib.sh



if [[ ! -e $noisy_root/synth.json ]]; then
    "$DUALPOSE" synth --out "$noisy_root" --images 2000 --seed 0 \
        --depth-noise-mm 3 --depth-holes 0.05 --detection-noise
fi
if [[ ! -e $real_root/synth.json ]]; then
    "$DUALPOSE" synth --out "$real_root" --style real --images 2000 --seed 0
fi

for seed in ${SEEDS:-0 1}; do
    dpn=$out/dualposenet-seed$seed
    vinet=$out/vinet-seed$seed
    for pair in "$dpn|configs/synthetic.toml" "$vinet|configs/synthetic-vinet.toml"; do
        IFS='|' read -r run config <<<"$pair"
        mkdir -p "$run"
        timed "$run/train.done" "$run/train.seconds" \
            train --config "$config" --set "optim.seed=$seed" --out "$run" --resume
        touch "$run/train.done"
    done
    for split in test noisy real; do
        sets=()
        case $split in
        noisy) sets=(--set "data.root=$noisy_root") ;;
        real) sets=(--set "data.root=$real_root" --set data.test.style=real
            --set data.test.detections=segmentation_results/REAL275) ;;
        esac
        dir=$dpn/eval/$split
        timed "$dir/summary.json" "$dir/seconds" \
            eval --config configs/synthetic.toml --checkpoint "$dpn" --vinet "$vinet" \
            --out "$dir" "${sets[@]}"
        dir=$vinet/eval/$split
        timed "$dir/summary.json" "$dir/seconds" \
            eval --config configs/synthetic-vinet.toml --checkpoint "$vinet" \
            --out "$dir" "${sets[@]}"
    done
done

python3 scripts/vinet_table.py "$out"
