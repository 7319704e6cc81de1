#!/usr/bin/env bash
# Imitation (Fig. 7, App. B.3): BGES with β < 0 toward the shipped expert's reward-to-go
# embeddings vs ES, plus the variants tried when the target was missed:
#   zscore, zscore-es  rewards and WD scores z-scored (the public demo) instead of ranked
#   beta09             β = −0.9 instead of −0.5
#   states             attraction toward the expert's state sequences (`states` embedding);
#                      that expert file is made here from the run the shipped expert came
#                      from (ES seed 3 of the Swimmer config, trained first if missing)
# One bges-train run each, sequentially (each uses both cores); finished runs are skipped.
# Usage: [VARIANTS="bges es"] experiments/imitation.sh [SEEDS...] [-- SETS...]
set -euo pipefail
cd "$(dirname "$0")/.."
source experiments/common.sh
parse_args "0 1 2 3 4" "$@"
read -r -a variants <<< "${VARIANTS:-bges es zscore zscore-es beta09 states}"
states_expert=runs/experts/swimmer-states.npz
for variant in "${variants[@]}"; do
    if [[ $variant == states && ! -e $states_expert ]]; then
        sets_saved=("${sets[@]}"); sets=()
        train swimmer runs/swimmer/es-s3 3 --set algo=es
        sets=("${sets_saved[@]}")
        mkdir -p "$(dirname "$states_expert")"
        bges-eval runs/swimmer/es-s3 --episodes 20 --embedding states --save-expert "$states_expert"
    fi
    for seed in "${seeds[@]}"; do
        case $variant in
            bges) args=() ;;
            es) args=(--set algo=es) ;;
            zscore) args=(--set fitness_shaping=zscore) ;;
            zscore-es) args=(--set fitness_shaping=zscore --set algo=es) ;;
            beta09) args=(--set beta=-0.9) ;;
            states) args=(--set embedding=states --set "expert=$states_expert" --set save_embeddings=false) ;;
        esac
        train imitation "runs/imitation/$variant-s$seed" "$seed" "${args[@]}"
    done
done
