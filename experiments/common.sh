# Sourced by the experiment scripts: their command line, their runs as one bges-sweep, and
# the commit of finished runs' data to a results page.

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

# check_variants "PATTERNS" VARIANT...: exits 2, before any run starts, naming the first
# variant that none of the space-separated bash glob PATTERNS matches.
check_variants() {
    local known=${1//$'\n'/ } patterns variant pattern
    read -r -a patterns <<< "$known"
    shift
    for variant in "$@"; do
        for pattern in "${patterns[@]}"; do
            # shellcheck disable=SC2053  # the pattern is a glob on purpose
            [[ $variant == $pattern ]] && continue 2
        done
        echo "$(basename "$0"): unknown variant '$variant' (known: $known)" >&2
        exit 2
    done
}

# commit_results RESULTS_DIR RUNS_GLOB: copy every finished run under RUNS_GLOB (its config,
# summary, metrics) to RESULTS_DIR/runs and make the results pages' tables anew.
commit_results() {
    local results=$1 pattern=$2
    shopt -s nullglob
    local finished=($pattern/summary.json)
    shopt -u nullglob
    [[ ${#finished[@]} -gt 0 ]] || return 0
    python experiments/results_tables.py --add "$results" "${finished[@]%/summary.json}"
    python experiments/results_tables.py
}

# sweep_variant NAME CONFIG [--set KEY=VALUE ...]: one variant of the script's sweep: runs
# NAME-s<seed> from the shipped config CONFIG with the keys (bges-sweep --variant).
sweep_variants=()
sweep_variant() {
    local name=$1 keys="config=$2"
    shift 2
    while [[ $# -gt 0 ]]; do
        [[ $1 == --set ]] && shift
        keys+=" $1"
        shift
    done
    sweep_variants+=(--variant "$name $keys")
}

# run_sweep OUT: every variant on every seed as one bges-sweep into OUT (the command line's
# SETS over every run); finished runs are skipped, interrupted or failed ones resumed. A
# sweep with failed runs (exit 1) goes on to the caller's commit of the finished ones.
run_sweep() {
    local rc=0
    bges-sweep --seeds "$(IFS=,; echo "${seeds[*]}")" "${sweep_variants[@]}" "${sets[@]}" \
        --out "$1" || rc=$?
    if [[ $rc -eq 1 ]]; then
        echo "$(basename "$0"): some runs failed (bges-sweep said which); rerun to resume them" >&2
    elif [[ $rc -ne 0 ]]; then
        exit "$rc"
    fi
}
