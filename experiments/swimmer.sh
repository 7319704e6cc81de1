#!/usr/bin/env bash
# Fig. 6 (escaping local maxima): Swimmer-v5, 80 perturbations, BGES vs ES and the
# Hellinger / JS / KL / TV regularisers at the same budget, plus BGES with the paper's 100
# dual steps and with the reward-to-go embedding (constant and linear β), and BGES, Hellinger
# and KL with β 0.25 → 0 instead of 0.5 → 0 (beta25, hellinger-beta25, kl-beta25), and at the
# imitation config's step sizes σ = 0.01, η = 0.1 (App. B.3) instead of σ = η = 0.02 (b3steps
# for BGES, es-b3steps, hellinger-b3steps, kl-b3steps for the baselines), and with the
# `states` embedding standardised by the running observation statistics (obsnorm for BGES,
# hellinger-obsnorm, kl-obsnorm), and BGES with the function-preserving and the cold warm start
# of the dual instead of the relative one (function, cold). All as
# one bges-sweep into runs/swimmer/<variant>-s<seed>, seed by seed
# (concurrently, one worker each where the CPUs are fewer than the runs); finished runs
# are skipped, interrupted or failed ones resumed.
# Usage: [VARIANTS="bges es"] experiments/swimmer.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2 3 4" "$@"
read -r -a variants <<< "${VARIANTS:-bges es hellinger js kl tv dual100 rtg rtg-linear}"
regularizers="hellinger js kl tv"
check_variants "bges es dual100 rtg rtg-linear beta25 b3steps es-b3steps obsnorm function cold \
    $regularizers ${regularizers// /-beta25 }-beta25 ${regularizers// /-b3steps }-b3steps \
    ${regularizers// /-obsnorm }-obsnorm" "${variants[@]}"
# the reward-to-go runs of results/swimmer's "What we tried" were made with the paper's 100 dual steps
rtg=(--set embedding=reward_to_go --set save_embeddings=true --set dual_steps=100)
b3steps=(--set sigma=0.01 --set lr=0.1)
for variant in "${variants[@]}"; do
    case $variant in
        bges) args=() ;;
        es) args=(--set algo=es) ;;
        dual100) args=(--set dual_steps=100) ;;
        rtg) args=("${rtg[@]}" --set beta_schedule=constant) ;;
        rtg-linear) args=("${rtg[@]}") ;;
        beta25) args=(--set beta=0.25) ;;
        *-beta25) args=(--set "regularizer=${variant%-beta25}" --set beta=0.25) ;;
        b3steps) args=("${b3steps[@]}") ;;
        es-b3steps) args=(--set algo=es "${b3steps[@]}") ;;
        *-b3steps) args=(--set "regularizer=${variant%-b3steps}" "${b3steps[@]}") ;;
        obsnorm) args=(--set embedding_norm=obs) ;;
        function) args=(--set dual_warm_start=function) ;;
        cold) args=(--set dual_warm_start=none) ;;
        *-obsnorm) args=(--set "regularizer=${variant%-obsnorm}" --set embedding_norm=obs) ;;
        *) args=(--set "regularizer=$variant") ;;
    esac
    sweep_variant "$variant" swimmer "${args[@]}"
done
run_sweep runs/swimmer
