#!/usr/bin/env bash
# Fig. 8 again with the exact WD estimators (issue 30): TRPO on Hopper-v5, HalfCheetah-v5 and
# Walker2d-v5, 1 M timesteps each, with the trust regions
#   kl      KL-TRPO (the reference implementation's);
#   wd-b1   the WD trust region as 0.2 shipped it (B.1's random-feature exp-form dual, β = 1);
#   wdnew   the shipped WD trust region: exact WD_γ of the samples, debiased, whitened, β
#           adapted to S_γ ≈ 0.02 per iteration, line search at 0.03;
#   w2      the control without an estimator: closed-form W2² of the Gaussians, whitened,
#           the same β adaptation and line search;
# and the ablation on Hopper (what each of 1–4 adds, β = 1, no adaptation, no line search):
#   exact   the exact WD_γ only;  debias  + the Sinkhorn divergence;  whiten  + whitened cost.
# One bges-sweep into runs/trpo/<env>-<variant>-s<seed>, seed by seed (skipped when
# finished, resumed when interrupted; the runs go concurrently, one worker each where the
# CPUs are fewer than the runs), then the runs' data go to results/trpo/runs and the tables
# are made anew (experiments/results_tables.py).
# Usage: [ENVS="hopper halfcheetah walker2d"] [VARIANTS="kl wd-b1 wdnew w2"] \
#        experiments/trpo_exact.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2 3 4" "$@"
read -r -a envs <<< "${ENVS:-hopper halfcheetah walker2d}"
read -r -a variants <<< "${VARIANTS:-kl wd-b1 wdnew w2}"
check_variants "kl wd-b1 wdnew w2 exact debias whiten" "${variants[@]}"
exact=(--set trust_region=wd --set beta_target=0 --set max_wd=0)
declare -A args=(
    [kl]="--set trust_region=kl"
    [wd-b1]="--set trust_region=wd --set wd_dual=exp --set wd_debias=false --set wd_whiten=false --set beta_target=0 --set max_wd=0"
    [wdnew]="--set trust_region=wd"
    [w2]="--set trust_region=w2_gaussian"
    [exact]="${exact[*]} --set wd_debias=false --set wd_whiten=false"
    [debias]="${exact[*]} --set wd_debias=true --set wd_whiten=false"
    [whiten]="${exact[*]} --set wd_debias=true --set wd_whiten=true"
)
for env in "${envs[@]}"; do
    for variant in "${variants[@]}"; do
        # shellcheck disable=SC2086  # the variant's arguments are words on purpose
        sweep_variant "$env-$variant" "$env-trpo" ${args[$variant]}
    done
done
run_sweep runs/trpo
commit_results results/trpo "runs/trpo/*-s[0-9]*"
