#!/usr/bin/env bash
# The scale measurement of docs/datasets.md: a generated set of IMAGES images (CAMERA- or
# YCB-style), checked, prepared in each cache form and trained on for a few steps, with
# wall-clock times, peak memory (anonymous and file-backed resident memory, sampled every
# 0.2 s from /proc) and cache bytes per instance. Run it at two sizes to see what grows.
#
#   scripts/scale.sh camera 20000      CAMERA-style, 20,000 images
#   scripts/scale.sh ycb 20000         YCB-style frames
#
# Environment:
#   OUT       working folder (default /tmp/dualpose-scale-<style>-<images>; its data is kept
#             between runs, caches and runs are rebuilt)
#   STEPS     training steps (default 20)
#   PRESET    the network (default paper: 64 x 64 maps and 1,024 points, the real datasets' size)
#   FORMS     cache forms to prepare (default "exact compact")
#   TRAIN     cache forms to train on (default: the first of FORMS)
#   DUALPOSE  the dualpose binary (default: built here with `cargo build --release -p dualpose`)
#
# Prints one line per measured command; the results also go to $OUT/scale.tsv.
set -euo pipefail
cd "$(dirname "$0")/.."

style=${1:?style: camera or ycb}
images=${2:?number of images}
out=${OUT:-/tmp/dualpose-scale-$style-$images}
steps=${STEPS:-20}
preset=${PRESET:-paper}
forms=${FORMS:-exact compact}
train_forms=${TRAIN:-${forms%% *}}

# shellcheck source=scripts/lib.sh
source scripts/lib.sh
mkdir -p "$out"
table="$out/scale.tsv"
[[ -f "$table" ]] || printf 'style\timages\tstep\tform\tseconds\tpeak_rss_mb\tpeak_anon_mb\tpeak_file_mb\n' > "$table"

# Runs a command, sampling its resident memory; appends a row "<label> <form>" to the table.
measure() {
    local label=$1 form=$2
    shift 2
    local start peak=0 anon=0 file=0
    start=$(date +%s.%N)
    "$@" > "$out/$label-$form.log" 2>&1 &
    local pid=$!
    while kill -0 "$pid" 2>/dev/null; do
        if [[ -r /proc/$pid/status ]]; then
            read -r r a f < <(awk '/^VmRSS/{r=$2} /^RssAnon/{a=$2} /^RssFile/{f=$2} END{print r+0, a+0, f+0}' "/proc/$pid/status" 2>/dev/null || echo "0 0 0")
            (( r > peak )) && peak=$r
            (( a > anon )) && anon=$a
            (( f > file )) && file=$f
        fi
        sleep 0.2
    done
    local status=0
    wait "$pid" || status=$?
    local seconds
    seconds=$(echo "$(date +%s.%N) - $start" | bc)
    if [[ $status -ne 0 ]]; then
        echo "$label ($form) failed with status $status; see $out/$label-$form.log" >&2
        tail -5 "$out/$label-$form.log" >&2
        exit 1
    fi
    printf '%s\t%s\t%s\t%s\t%.1f\t%d\t%d\t%d\n' "$style" "$images" "$label" "$form" "$seconds" \
        $((peak / 1024)) $((anon / 1024)) $((file / 1024)) | tee -a "$table"
}

data="$out/data"
case $style in
    camera)
        kind=nocs
        list='style = "camera"
list = "train_list.txt"
pose_source = "coord"'
        ;;
    ycb)
        kind=ycb
        list='list = "image_sets/train.txt"'
        ;;
    *) echo "style must be camera or ycb" >&2; exit 2 ;;
esac

if [[ ! -f "$data/synth.json" ]]; then
    rm -rf "$data"
    measure synth - "$DUALPOSE" synth --style "$style" --images "$images" --out "$data" \
        --holdout-fraction 0 --test-fraction 0
fi
du -sb "$data" | awk -v n="$images" '{printf "dataset: %.0f bytes per image\n", $1 / n}'

for form in $forms; do
    config="$out/config-$form.toml"
    cat > "$config" <<EOF
[data]
root = "$data"
cache_dir = "$out/cache-$form"
batch_size = 32
cache_form = "$form"

[[data.train]]
kind = "$kind"
$list

[model]
preset = "$preset"

[optim]
lr = 1e-3
max_steps = $steps

[checkpoint]
every = $steps

[log]
every = 5
EOF
    if [[ $form == exact ]]; then
        measure check-data "$form" "$DUALPOSE" check-data --config "$config"
    fi
    rm -rf "$out/cache-$form" "$out/run-$form"
    measure prepare "$form" "$DUALPOSE" prepare --config "$config"
    du -sb "$out/cache-$form/train-0" | awk '{print "cache bytes:", $1}'
    python3 -c "import json,sys; m=json.load(open(sys.argv[1])); n=sum(s['records'] for s in m['shards']); print('instances:', n)" \
        "$out/cache-$form/train-0/manifest.json"
    if [[ " $train_forms " == *" $form "* ]]; then
        measure train "$form" "$DUALPOSE" train --config "$config" --out "$out/run-$form"
    fi
done
