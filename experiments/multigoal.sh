#!/usr/bin/env bash
# Repulsion and attraction (Alg. 8, App. B.4, Figs. 11-12) on bges/Multigoal-v0: the shipped
# multigoal config with β = 5 (repel), 2 (repel2), 10 (repel10), 0 (two independent learners)
# and -10 (attract), seeds 0-11, into runs/multigoal/<variant>-s<seed>, then the table of
# experiments/multigoal_table.py (results/multigoal).
# All as one bges-sweep into runs/multigoal/<variant>-s<seed>, seed by seed
# (concurrently, one worker each where the CPUs are fewer than the runs); finished runs
# are skipped, interrupted or failed ones resumed.
# Usage: [VARIANTS="repel independent attract"] experiments/multigoal.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2 3 4 5 6 7 8 9 10 11" "$@"
read -r -a variants <<< "${VARIANTS:-repel repel2 repel10 independent attract}"
check_variants "repel repel2 repel10 independent attract attract5" "${variants[@]}"
for variant in "${variants[@]}"; do
    case $variant in
        repel) args=(--set beta=5) ;;
        repel2) args=(--set beta=2) ;;
        repel10) args=(--set beta=10) ;;
        independent) args=(--set beta=0) ;;
        attract) args=(--set beta=-10) ;;
        attract5) args=(--set beta=-5) ;;
    esac
    sweep_variant "$variant" multigoal "${args[@]}"
done
run_sweep runs/multigoal
python experiments/multigoal_table.py runs/multigoal
