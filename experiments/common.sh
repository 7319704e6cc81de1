# Sourced by the experiment scripts: their command line and one skippable bges-train run.

# parse_args "DEFAULT SEEDS" [SEEDS...] [-- SETS...]: sets the arrays `seeds` and `sets`
# (the latter as `--set KEY=VALUE` pairs for bges-train).
parse_args() {
    read -r -a seeds <<< "$1"
    shift
    sets=()
    if [[ $# -gt 0 ]]; then
        seeds=()
        while [[ $# -gt 0 && "$1" != "--" ]]; do seeds+=("$1"); shift; done
        [[ $# -gt 0 ]] && shift
        for e in "$@"; do sets+=(--set "$e"); done
    fi
}

# train CONFIG OUT SEED [ARGS...]: one run into OUT, skipped when OUT has already finished.
train() {
    local config=$1 out=$2 seed=$3
    shift 3
    [[ -e "$out/summary.json" ]] && return 0
    rm -rf "$out"
    bges-train --config "$config" --set "seed=$seed" "$@" "${sets[@]}" --out "$out" --no-progress
}
