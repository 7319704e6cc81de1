#!/usr/bin/env bash
# Fig. 8 (App. B.1): TRPO with no, KL and Wasserstein trust regions on Hopper-v5,
# HalfCheetah-v5 and Walker2d-v5, 1 M timesteps (977 iterations of 1024 steps) each.
# β of the WD trust region is picked from {0.1, 1, 10} on Hopper seed 0 (the best final eval
# return; experiments/trpo_beta.py), then fixed for every env and seed. Two bges-sweeps (seed 0, then every seed) into
# runs/trpo/<env>-<variant>-s<seed>; finished runs are skipped, interrupted ones resumed.
# Usage: [ENVS="hopper halfcheetah walker2d"] experiments/trpo.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2" "$@"
read -r -a envs <<< "${ENVS:-hopper halfcheetah walker2d}"
wd=(--set trust_region=wd)  # the configs' wd_states = 64
# the comparison on seed 0 first (β = 1), then β on Hopper seed 0, then the other seeds
for env in "${envs[@]}"; do
    sweep_variant "$env-kl" "$env-trpo" --set trust_region=kl
    sweep_variant "$env-none" "$env-trpo" --set trust_region=none
    sweep_variant "$env-wd-b1" "$env-trpo" "${wd[@]}" --set beta=1
done
for beta in 0.1 10; do sweep_variant "hopper-wd-b$beta" hopper-trpo "${wd[@]}" --set "beta=$beta"; done
all_seeds=("${seeds[@]}")
seeds=(0)
run_sweep runs/trpo
beta=$(python experiments/trpo_beta.py runs/trpo/hopper-wd-b{0.1,1,10}-s0)
echo "WD trust region: beta = $beta (chosen on Hopper seed 0)"
seeds=("${all_seeds[@]}")
sweep_variants=()
for env in "${envs[@]}"; do
    sweep_variant "$env-kl" "$env-trpo" --set trust_region=kl
    sweep_variant "$env-none" "$env-trpo" --set trust_region=none
    sweep_variant "$env-wd-b$beta" "$env-trpo" "${wd[@]}" --set "beta=$beta"
done
run_sweep runs/trpo
