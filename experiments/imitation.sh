#!/usr/bin/env bash
# Imitation (Fig. 7, App. B.3): BGES with β < 0 toward the shipped expert's reward-to-go
# embeddings vs ES, plus the variants tried when the target was missed:
#   zscore, zscore-es  rewards and WD scores z-scored (the public demo) instead of ranked
#   beta09             β = −0.9 instead of −0.5
#   rtg-norm           reward-to-go with each coordinate standardised by the expert's
#                      mean and std (embedding_norm = "expert")
#   steps02, steps02-es  BGES and ES with the Swimmer config's step sizes (σ = 0.02,
#                      η = 0.02) instead of B.3's (σ = 0.01, η = 0.1); steps02-es is the
#                      same run as `experiments/swimmer.sh`'s es (ES reads no embedding)
#   states-steps02     the `states` attraction with those step sizes
#   states             attraction toward the same expert's state sequences
#                      (`bges-train --config imitation-states`); its ES baseline is `es`
# All as one bges-sweep into runs/imitation/<variant>-s<seed>, seed by seed
# (concurrently, one worker each where the CPUs are fewer than the runs); finished runs
# are skipped, interrupted or failed ones resumed.
# Usage: [VARIANTS="bges es"] experiments/imitation.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2 3 4" "$@"
read -r -a variants <<< "${VARIANTS:-bges es states zscore zscore-es beta09}"
check_variants "bges es states zscore zscore-es beta09 rtg-norm steps02 steps02-es \
    states-steps02" "${variants[@]}"
steps02=(--set sigma=0.02 --set lr=0.02)
for variant in "${variants[@]}"; do
    config=imitation
    case $variant in
        bges) args=() ;;
        es) args=(--set algo=es) ;;
        states) config=imitation-states args=() ;;
        zscore) args=(--set fitness_shaping=zscore) ;;
        zscore-es) args=(--set fitness_shaping=zscore --set algo=es) ;;
        beta09) args=(--set beta=-0.9) ;;
        rtg-norm) args=(--set embedding_norm=expert) ;;
        steps02) args=("${steps02[@]}") ;;
        steps02-es) args=("${steps02[@]}" --set algo=es) ;;
        states-steps02) config=imitation-states args=("${steps02[@]}") ;;
    esac
    sweep_variant "$variant" "$config" "${args[@]}"
done
run_sweep runs/imitation
