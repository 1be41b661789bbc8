#!/usr/bin/env bash
# The cost of VI-Net beside DualPoseNet, side by side in one run (docs/benchmarks.md, "VI-Net
# against DualPoseNet"): parameters, training samples/s, batch-1 inference ms per object and each
# process's peak resident memory, for both networks' small and paper presets; each measurement is
# its own process, so that its peak memory is its own. Run it on an idle machine.
#
#   DUALPOSE=target/release/dualpose scripts/vinet_cost.sh [OUT_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/vinet-cost}
mkdir -p "$out"
# shellcheck source=scripts/lib.sh
source scripts/lib.sh
batch_small=${BATCH_SMALL:-32}
batch_paper=${BATCH_PAPER:-8}
for preset in small paper; do
    batch=$batch_small
    [[ $preset == paper ]] && batch=$batch_paper
    "$DUALPOSE" bench model --config "$preset" --batch "$batch" --refine-iters 1 \
        --json "$out/dualposenet-$preset.json"
    "$DUALPOSE" bench vinet --config "$preset" --batch "$batch" --json "$out/vinet-$preset.json"
done
python3 - "$out" <<'PY'
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
print("| network | preset | parameters | batch | training samples/s | inference ms per object | peak RSS (MiB) |")
print("|---|---|---|---|---|---|---|")
for preset in ["small", "paper"]:
    for net in ["dualposenet", "vinet"]:
        r = json.loads((out / f"{net}-{preset}.json").read_text())
        name = "DualPoseNet" if net == "dualposenet" else "VI-Net"
        print(f"| {name} | {preset} | {r['params']:,} | {r['batch']} | {r['train_samples_per_s']:.1f} "
              f"| {r['infer_ms_per_instance']:.1f} | {r['peak_rss_mib']:.0f} |")
PY
