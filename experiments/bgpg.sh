#!/usr/bin/env bash
# Issue 20 (App. B.1, Algorithms 5 and 6): BGPG with off-policy (Alg. 6) and on-policy
# (Alg. 5) embeddings, β = −1 as a trust region, against PPO-clip on Hopper-v5, HalfCheetah-v5
# and Walker2d-v5, 1 M timesteps each (the shipped <env>-bgpg and <env>-ppo configs), into
# runs/bgpg/<env>-<variant>-s<seed>; KL-TRPO's runs are experiments/trpo.sh's. Variants:
#   off, on, ppo  BGPG off-policy, BGPG on-policy, PPO-clip (the default set)
#   off-b<β>      BGPG off-policy with β instead of −1 (off-b-10: β = −10, off-b-0.1: −0.1)
# All as one bges-sweep, seed by seed (concurrently, one worker each where the CPUs are fewer
# than the runs); finished runs are skipped, interrupted or failed ones resumed.
# Usage: [ENVS="hopper halfcheetah walker2d"] [VARIANTS="off on ppo"] experiments/bgpg.sh
#        [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2" "$@"
read -r -a envs <<< "${ENVS:-hopper halfcheetah walker2d}"
read -r -a variants <<< "${VARIANTS:-off on ppo}"
check_variants "off on ppo off-b*" "${variants[@]}"
for env in "${envs[@]}"; do
    for variant in "${variants[@]}"; do
        config=$env-bgpg
        case $variant in
            off) args=() ;;
            on) args=(--set bgpg_embedding=on_policy --set bgpg_fresh=0) ;;  # as in 0.2
            ppo) config=$env-ppo args=() ;;
            off-b*) args=(--set "beta=${variant#off-b}") ;;
        esac
        sweep_variant "$env-$variant" "$config" "${args[@]}"
    done
done
run_sweep runs/bgpg
