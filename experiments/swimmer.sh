#!/usr/bin/env bash
# Fig. 6 (escaping local maxima): Swimmer-v5, 80 perturbations, BGES vs ES and the
# Hellinger / JS / KL / TV regularisers at the same budget. One bges-train run each,
# sequentially (each uses both cores). Usage: experiments/swimmer.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2" "$@"
for variant in bges es hellinger js kl tv; do
    for seed in "${seeds[@]}"; do
        case $variant in
            bges) args=() ;;
            es) args=(--set algo=es) ;;
            *) args=(--set "regularizer=$variant") ;;
        esac
        train swimmer "runs/swimmer/$variant-s$seed" "$seed" "${args[@]}"
    done
done
