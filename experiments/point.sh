#!/usr/bin/env bash
# Deceptive Point (App. B.2): BGES vs ES on seeds 0-4, and the Fig. 10 ablations of BGES
# (embeddings final state / reward-to-go; 1 and 5 previous policies), and BGES with the
# function-preserving or the cold warm start of the dual (function, cold). One bges-train run each,
# sequentially (each uses both cores); finished runs are skipped.
# Usage: [VARIANTS="bges es"] experiments/point.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2 3 4" "$@"
read -r -a variants <<< "${VARIANTS:-bges es final rtg prev1 prev5}"
check_variants "bges es rtg final prev1 prev5 function cold" "${variants[@]}"
for variant in "${variants[@]}"; do
    for seed in "${seeds[@]}"; do
        case $variant in
            bges) args=() ;;
            es) args=(--set algo=es) ;;
            rtg) args=(--set embedding=reward_to_go) ;;
            final) args=(--set embedding=final_state) ;;
            prev1) args=(--set num_prev=1) ;;
            prev5) args=(--set num_prev=5) ;;
            function) args=(--set dual_warm_start=function) ;;
            cold) args=(--set dual_warm_start=none) ;;
        esac
        train point "runs/point/$variant-s$seed" "$seed" "${args[@]}"
    done
done
