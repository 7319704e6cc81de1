#!/usr/bin/env bash
# Issue 20 (App. B.1, Algorithms 5 and 6): BGPG with off-policy (Alg. 6) and on-policy
# (Alg. 5) embeddings, β = −1 as a trust region, against PPO-clip on Hopper-v5, HalfCheetah-v5
# and Walker2d-v5, 1 M timesteps each (the shipped <env>-bgpg and <env>-ppo configs), into
# runs/bgpg/<env>-<variant>-s<seed>; KL-TRPO's runs are experiments/trpo.sh's. One bges-train
# run after the other, seed by seed; finished runs are skipped, interrupted ones resumed.
# Usage: [ENVS="hopper halfcheetah walker2d"] experiments/bgpg.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2" "$@"
read -r -a envs <<< "${ENVS:-hopper halfcheetah walker2d}"
for seed in "${seeds[@]}"; do
    for env in "${envs[@]}"; do
        train "$env-bgpg" "runs/bgpg/$env-off-s$seed" "$seed"
        train "$env-bgpg" "runs/bgpg/$env-on-s$seed" "$seed" --set bgpg_embedding=on_policy
        train "$env-ppo" "runs/bgpg/$env-ppo-s$seed" "$seed"
    done
done
