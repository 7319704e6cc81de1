#!/usr/bin/env bash
# Fig. 6 (escaping local maxima): Swimmer-v5, 80 perturbations, BGES vs ES and the
# Hellinger / JS / KL / TV regularisers at the same budget. One bges-train run each,
# sequentially (each uses both cores). Usage: experiments/swimmer.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
seeds=(0 1 2)
extra=()
if [[ $# -gt 0 ]]; then
    seeds=()
    while [[ $# -gt 0 && "$1" != "--" ]]; do seeds+=("$1"); shift; done
    [[ $# -gt 0 ]] && shift && extra=("$@")
fi
sets=()
for e in "${extra[@]}"; do sets+=(--set "$e"); done
for variant in bges es hellinger js kl tv; do
    for seed in "${seeds[@]}"; do
        case $variant in
            bges) args=() ;;
            es) args=(--set algo=es) ;;
            *) args=(--set "regularizer=$variant") ;;
        esac
        out="runs/swimmer/$variant-s$seed"
        [[ -e "$out/summary.json" ]] && continue
        rm -rf "$out"
        bges-train --config swimmer --set "seed=$seed" "${args[@]}" "${sets[@]}" \
            --out "$out" --no-progress
    done
done
