#!/usr/bin/env bash
# Deceptive Quadruped (App. B.2): BGES vs ES, reward-to-go embedding. The config runs 200
# iterations (≈ 15 min per run on 2 cores); pass `-- iterations=N` for shorter runs, and
# rerun with a larger N to continue finished runs (bges-train --resume, bit for bit). All as
# one bges-sweep into runs/quadruped/<variant>-s<seed>, seed by seed
# (concurrently, one worker each where the CPUs are fewer than the runs); finished runs
# are skipped, interrupted or failed ones resumed.
# VARIANTS=positions: BGES with Point's recipe instead of the paper's (the torso's path in
# the plane as the embedding, β annealed 0.5 → 0 over the first 100 iterations).
# Usage: [VARIANTS="bges es"] experiments/quadruped.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2 3 4" "$@"
read -r -a variants <<< "${VARIANTS:-bges es}"
check_variants "bges es positions" "${variants[@]}"
for variant in "${variants[@]}"; do
    case $variant in
        bges) args=() ;;
        es) args=(--set algo=es) ;;
        positions) args=(--set embedding=positions --set beta_schedule=linear) ;;
    esac
    sweep_variant "$variant" quadruped "${args[@]}"
done
run_sweep runs/quadruped
