#!/usr/bin/env bash
# BGPG with the exact, debiased WD (issue 30) on Hopper-v5 and Walker2d-v5, 1 M timesteps each:
#   off    Alg. 6, off-policy (state, action) embeddings (the shipped hopper-bgpg, walker2d-bgpg);
#   on     Alg. 5 as printed, μ_θ from fresh rollouts of π_θ once per iteration (the shipped
#          on-policy setting, bgpg_fresh = 1): 2048 steps an iteration, so 489 iterations;
#   onrw   on-policy by reweighting the batch alone (bgpg_fresh = 0, as in 0.2), 977 iterations;
# the KL-TRPO runs of experiments/trpo_exact.sh (runs/trpo/<env>-kl-s<seed>) are the reference.
# One bges-sweep into runs/bgpg/<env>-<variant>-s<seed>, seed by seed (skipped when
# finished, resumed when interrupted; concurrently, one worker each where the CPUs are fewer
# than the runs), then the runs' data go to results/bgpg/runs and the tables are made anew
# (experiments/results_tables.py).
# Usage: [ENVS="hopper walker2d"] [VARIANTS="off on onrw"] experiments/bgpg_exact.sh \
#        [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2" "$@"
read -r -a envs <<< "${ENVS:-hopper walker2d}"
read -r -a variants <<< "${VARIANTS:-off on onrw}"
check_variants "off on onrw" "${variants[@]}"
declare -A args=(
    [off]=""
    [on]="--set bgpg_embedding=on_policy --set iterations=489"
    [onrw]="--set bgpg_embedding=on_policy --set bgpg_fresh=0"
)
for env in "${envs[@]}"; do
    for variant in "${variants[@]}"; do
        # on-policy on Hopper only (the issue's plan)
        [[ $variant == off || $env == hopper ]] || continue
        # shellcheck disable=SC2086  # the variant's arguments are words on purpose
        sweep_variant "$env-$variant" "$env-bgpg" ${args[$variant]}
    done
done
run_sweep runs/bgpg
commit_results results/bgpg "runs/bgpg/*-s[0-9]*"
commit_results results/bgpg "runs/trpo/hopper-kl-s[0-9]*"
commit_results results/bgpg "runs/trpo/walker2d-kl-s[0-9]*"
