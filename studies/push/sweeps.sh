#!/bin/bash
# The push study's sweeps on the 11 push tasks (studies/push/README.md), two at a time on
# two cores. Usage, from the repository root: studies/push/sweeps.sh [OUT]. Each line is one
# resumable sweep (experiments.push_loop); the rate rule's perturbation is the planner's
# seed with a 1e-6 jitter of the encoded poses.
set -euo pipefail
OUT=${1:-outputs/push}
M=models/checkpoints/push
{
  for seed in 0 1; do
    for model in push_sepn push_sepn_ja; do
      for cond in push push_noisy; do
        echo "--controller learned --model $M/$model.pt --servo seed=$seed pose_jitter=1e-6 --tasks diagrams/push_tasks.yaml --config diagrams/$cond.yaml --out $OUT/${model}_${cond}_seed$seed"
      done
    done
  done
} | xargs -P 2 -I{} sh -c 'python -m sepn_drake.experiments.push_loop {} > /dev/null'
