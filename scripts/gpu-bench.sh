#!/usr/bin/env bash
# The GPU benchmark of the paper network, for docs/benchmarks.md: builds the release binary with
# the wgpu backend (unless DUALPOSE_BIN names one), prints the adapter, runs
# `bench model --config paper --backend wgpu` at batch 8 and 64 and 200 training steps of the
# paper network on a generated dataset, and prints a Markdown table ready to paste.
#
#   scripts/gpu-bench.sh [OUT_DIR]          (default: target/gpu-bench)
#
# Needs no network once the crates are in cargo's cache (the build runs with --offline when
# CARGO_OFFLINE=1). Set CUBECL_WGPU_DEFAULT_DEVICE to pick another adapter, e.g. `Cpu` for Mesa
# lavapipe (a software rasteriser: expect minutes per step of the paper network), and
# GPU_BENCH_CONFIG=small GPU_BENCH_STEPS=16 to check the script itself quickly.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-target/gpu-bench}
config=${GPU_BENCH_CONFIG:-paper}
steps=${GPU_BENCH_STEPS:-200}
mkdir -p "$out"
start=$(date +%s)
elapsed() { echo "$(( $(date +%s) - start )) s"; }

bin=${DUALPOSE_BIN:-}
if [ -z "$bin" ]; then
    offline=()
    [ "${CARGO_OFFLINE:-0}" = 1 ] && offline=(--offline)
    echo "== building the release binary with wgpu ($(elapsed))"
    cargo build --release "${offline[@]}" -p dualpose --features wgpu
    bin=${CARGO_TARGET_DIR:-target}/release/dualpose
fi

echo "== adapter ($(elapsed))"
if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
fi

# The value of a top-level key of a pretty-printed JSON file written by `bench model --json`:
# a string as it is, a number with 3 significant digits.
json_value() {
    local line
    line=$(grep -m1 "^  \"$1\": " "$2" | sed "s/^  \"$1\": //; s/,$//")
    case $line in
        \"*) line=${line#\"}; echo "${line%\"}" ;;
        *) awk -v v="$line" 'BEGIN { printf "%.3g\n", v }' ;;
    esac
}

for batch in 8 64; do
    echo "== bench model --config $config --backend wgpu --batch $batch ($(elapsed))"
    "$bin" bench model --config "$config" --backend wgpu --batch "$batch" --iters 5 \
        --refine-iters 20 --json "$out/model-b$batch.json"
done

echo "== $steps training steps of the $config network at batch 64 on generated data ($(elapsed))"
rm -rf "$out/run"
train_start=$(date +%s)
"$bin" train --config configs/synthetic.toml --backend wgpu --out "$out/run" \
    --set data.root="$out/data" --set data.cache_dir="$out/cache" \
    --set data.synthesize.images=400 --set model.preset="$config" --set data.batch_size=64 \
    --set optim.max_steps="$steps" --set optim.lr=1e-4 --set log.every=$(( steps / 8 > 0 ? steps / 8 : 1 )) \
    --set checkpoint.every="$steps" --set eval.every=0 --set log.plots=false
train_s=$(( $(date +%s) - train_start ))
# The steady rate: the mean samples/s of the logged windows after the first.
steady=$(tail -n +2 "$out/run/log.jsonl" | sed -n 's/.*"samples_per_s":\([0-9.e+-]*\).*/\1/p' \
    | awk '{ s += $1; n += 1 } END { if (n) printf "%.1f", s / n; else print "n/a" }')

device=$(json_value device_name "$out/model-b8.json")
echo
echo "### $(date +%F), ${device:-unknown adapter} (wgpu), $config network, \`scripts/gpu-bench.sh\`"
echo
echo "| measurement | batch 8 | batch 64 |"
echo "|---|---|---|"
row() {
    local cells="" f
    for f in "$out/model-b8.json" "$out/model-b64.json"; do
        local v
        v=$(json_value "$2" "$f")
        [ -n "${3:-}" ] && v="$v / $(json_value "$3" "$f")"
        cells="$cells | $v"
    done
    echo "| $1$cells |"
}
row "training samples/s (\`bench model\`, $(json_value optimizer "$out/model-b8.json") Adam)" train_samples_per_s
row "Adam step alone, device / host (s)" device_adam_step_s fused_adam_step_s
row "inference, batch 1 (ms)" infer_ms_per_instance
row "refinement (s per iteration)" refine_s_per_iter
echo
echo "$steps training steps at batch 64 (\`dualpose train\`, preparation included): ${train_s} s; steady ${steady} samples/s"
echo "total $(elapsed)"
