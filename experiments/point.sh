#!/usr/bin/env bash
# Deceptive Point (App. B.2): BGES vs ES on seeds 0-29, and on request (VARIANTS) the Fig. 10
# ablations of BGES (embeddings final state / reward-to-go; 1 and 5 previous policies) and
# BGES with the function-preserving or the cold warm start of the dual (function, cold).
# One bges-sweep into runs/point/<variant>-s<seed>: the runs go concurrently, one worker
# each where the CPUs are fewer than the runs (the results do not depend on the worker
# count); finished runs are skipped, interrupted ones resumed. Then the runs' data go to
# results/point/runs and the tables are made anew (experiments/results_tables.py).
# Usage: [VARIANTS="bges es"] experiments/point.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "$(seq -s ' ' 0 29)" "$@"
read -r -a variants <<< "${VARIANTS:-bges es}"
check_variants "bges es rtg final prev1 prev5 function cold" "${variants[@]}"
declare -A keys=(
    [bges]=""
    [es]="algo=es"
    [rtg]="embedding=reward_to_go"
    [final]="embedding=final_state"
    [prev1]="num_prev=1"
    [prev5]="num_prev=5"
    [function]="dual_warm_start=function"
    [cold]="dual_warm_start=none"
)
sweep=()
for variant in "${variants[@]}"; do sweep+=(--variant "$variant ${keys[$variant]}"); done
bges-sweep --config point --seeds "$(IFS=,; echo "${seeds[*]}")" "${sweep[@]}" "${sets[@]}" \
    --out runs/point
commit_results results/point "runs/point/*-s[0-9]*"
