#!/usr/bin/env bash
# Fig. 8 in two fair frames (issue 36): TRPO on Hopper-v5, HalfCheetah-v5 and Walker2d-v5,
# 1 M timesteps each, against KL-TRPO's committed runs (experiments/trpo_exact.sh's `kl`).
# Second order — the natural step with the metric swapped, KL-TRPO's CG and line search:
#   w2n      w2_natural: closed-form W2² of the Gaussians, whitened, wd_step = 0.02;
#   w2n-raw  the same in raw action units;
#   wdn      wd_natural: the sampled actions' debiased S_γ, whitened, wd_step = 0.02.
# First order — policy_steps Adam steps on L − β·D, β adapted on the penalised update's D
# before the line search (the line search a safety net above the rule's doubling threshold):
#   klp      kl_penalty: D the KL, target 0.01, cap 0.02 (PPO's adaptive KL);
#   w2p      w2_gaussian: D the whitened W2², target 0.02, cap 0.04;
#   wdp      wd: D the whitened S_γ of the sampled actions, target 0.02, cap 0.04.
# (A whitened W2² of 0.02 is a mean move of KL 0.01, KL-TRPO's max_kl.) The step-size control:
#   kl3      KL-TRPO at max_kl = 0.03, the KL per iteration that wd_natural's S_γ ≤ 0.02 and
#            wd's target give (the entropic S_γ of a move is below its W2²).
# One bges-sweep into runs/trpo/<env>-<variant>-s<seed> (skipped when finished, resumed
# when interrupted), then the runs' data go to results/trpo/runs and the tables are made anew.
# Usage: [ENVS="hopper halfcheetah walker2d"] [VARIANTS="w2n wdn klp w2p wdp"] \
#        experiments/trpo_fair.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2 3 4" "$@"
read -r -a envs <<< "${ENVS:-hopper halfcheetah walker2d}"
read -r -a variants <<< "${VARIANTS:-w2n wdn klp w2p wdp}"
check_variants "w2n w2n-raw wdn klp w2p wdp kl3" "${variants[@]}"
declare -A args=(
    [w2n]="--set trust_region=w2_natural --set wd_whiten=true --set wd_step=0.02"
    [w2n-raw]="--set trust_region=w2_natural --set wd_whiten=false --set wd_step=0.02"
    [wdn]="--set trust_region=wd_natural --set wd_step=0.02"
    [klp]="--set trust_region=kl_penalty --set beta_target=0.01 --set max_wd=0.02"
    [w2p]="--set trust_region=w2_gaussian --set beta_target=0.02 --set max_wd=0.04"
    [wdp]="--set trust_region=wd --set beta_target=0.02 --set max_wd=0.04"
    [kl3]="--set trust_region=kl --set max_kl=0.03"
)
for env in "${envs[@]}"; do
    for variant in "${variants[@]}"; do
        # shellcheck disable=SC2086  # the variant's arguments are words on purpose
        sweep_variant "$env-$variant" "$env-trpo" ${args[$variant]}
    done
done
run_sweep runs/trpo
for variant in "${variants[@]}"; do
    commit_results results/trpo "runs/trpo/*-$variant-s[0-9]*"
done
