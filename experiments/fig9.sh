#!/usr/bin/env bash
# Fig. 9 (App. B.1): the WD trust region computed by alternating optimisation (trust_region =
# wd, T = 5 test-function steps per policy step) against the particle approximation
# (trust_region = wd_particles), both with M = 16 actions (particles) per state at 128 states
# per iteration, β = 1, on Hopper-v5, seeds 0-4, 150 iterations (154 k timesteps) each, as
# one bges-sweep into runs/fig9/<method>-s<seed>, at one WD budget: the line search halves
# every update until the exact WD_γ of the samples grew by at most max_wd = 0.01 (for both
# methods the same measure). AO uses B.1's random-feature dual (wd_dual = exp), as the paper's Fig. 9 does.
# The timing half of Fig. 9 is `bges-bench wd-trust`.
# Usage: experiments/fig9.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2 3 4" "$@"
common=(--set iterations=150 --set wd_action_samples=16 --set beta=1 --set wd_states=128
        --set max_wd=0.01 --set beta_target=0 --set wd_debias=false --set wd_whiten=false)
sweep_variant ao5 hopper-trpo "${common[@]}" --set trust_region=wd --set ao_steps=5 \
    --set wd_dual=exp
sweep_variant particles hopper-trpo "${common[@]}" --set trust_region=wd_particles
run_sweep runs/fig9
commit_results results/trpo "runs/fig9/*-s[0-9]*"
