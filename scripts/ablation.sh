#!/usr/bin/env bash
# Queue the paper's ablations as DVC experiments and start the queue (one at a time):
#   loss variants disp, depth, disp+depth (Table 3) and disp+fgbg over lambda in
#   0, 0.2, ..., 1.0 (Tables 4-5 and the lambda curve), for each seed in $SEEDS (default: 0).
# Then: `dvc queue status` to follow, `dvc exp show --only-changed` to compare.
# Queued experiments copy only git-tracked files: commit your changes first.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
for seed in ${SEEDS:-0}; do
    seeds=(-S "pretrain.seed=$seed" -S "finetune.seed=$seed")
    for variant in disp depth disp+depth; do
        dvc exp run --queue -n "${variant/+/-}-seed$seed" -S "loss.variant=$variant" "${seeds[@]}"
    done
    for lambda in 0 0.2 0.4 0.6 0.8 1.0; do
        dvc exp run --queue -n "fgbg-lambda${lambda/./}-seed$seed" \
            -S loss.variant=disp+fgbg -S "loss.lambda=$lambda" "${seeds[@]}"
    done
done
dvc queue start --jobs 1
echo "queued; follow with: dvc queue status; compare with: dvc exp show --only-changed"
