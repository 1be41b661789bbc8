# Shared by the drivers in scripts/ (source it from the repository root, after `set -euo
# pipefail`):
# - DUALPOSE: the dualpose binary, built here with the README's release command unless given;
# - now / elapsed T0: wall-clock seconds since T0 (one decimal);
# - timed MARKER SECONDS_FILE ARGS...: runs `dualpose ARGS` unless MARKER exists (a finished
#   step of an interrupted driver is not run again), writing its wall time to SECONDS_FILE.

if [[ -z "${DUALPOSE:-}" ]]; then
    cargo build --release -p dualpose
    DUALPOSE="${CARGO_TARGET_DIR:-target}/release/dualpose"
fi

now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f\n", b - a }'; }

timed() {
    local marker=$1 seconds_file=$2
    shift 2
    if [[ -e $marker ]]; then
        echo "--- done already: $marker"
        return 0
    fi
    echo "+++ dualpose $*"
    local t0
    t0=$(now)
    "$DUALPOSE" "$@"
    mkdir -p "$(dirname "$seconds_file")"
    elapsed "$t0" >"$seconds_file"
}
