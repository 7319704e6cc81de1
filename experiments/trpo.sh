#!/usr/bin/env bash
# Fig. 8 (App. B.1): TRPO with no, KL and Wasserstein trust regions on Hopper-v5,
# HalfCheetah-v5 and Walker2d-v5, 1 M timesteps (977 iterations of 1024 steps) each.
# β of the WD trust region is picked from {0.1, 1, 10} on Hopper seed 0 (the best final eval
# return; experiments/trpo_beta.py), then fixed for every env and seed. One bges-train run
# after the other into runs/trpo/<env>-<variant>-s<seed>; finished runs are skipped.
# Usage: [ENVS="hopper halfcheetah walker2d"] experiments/trpo.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2" "$@"
read -r -a envs <<< "${ENVS:-hopper halfcheetah walker2d}"
wd=(--set trust_region=wd)  # the configs' wd_states = 64
run() {  # run ENV VARIANT SEED ARGS...
    local env=$1 variant=$2 seed=$3
    shift 3
    train "$env-trpo" "runs/trpo/$env-$variant-s$seed" "$seed" "$@"
}
# the comparison on seed 0 first (β = 1), then β on Hopper seed 0, then the other seeds
for env in "${envs[@]}"; do
    run "$env" kl 0 --set trust_region=kl
    run "$env" none 0 --set trust_region=none
    run "$env" wd-b1 0 "${wd[@]}" --set beta=1
done
for beta in 0.1 10; do run hopper "wd-b$beta" 0 "${wd[@]}" --set "beta=$beta"; done
beta=$(python experiments/trpo_beta.py runs/trpo/hopper-wd-b{0.1,1,10}-s0)
echo "WD trust region: beta = $beta (chosen on Hopper seed 0)"
for seed in "${seeds[@]}"; do
    for env in "${envs[@]}"; do
        run "$env" kl "$seed" --set trust_region=kl
        run "$env" none "$seed" --set trust_region=none
        run "$env" "wd-b$beta" "$seed" "${wd[@]}" --set "beta=$beta"
    done
done
