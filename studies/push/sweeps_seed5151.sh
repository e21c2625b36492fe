#!/bin/bash
# The push sweeps on a task set of this study's own seed (5151, studies/push/tasks/), as on
# the 11 (sweeps.sh): the learned servo under the rate rule, and the scripted push.
set -euo pipefail
OUT=${1:-outputs/push}
M=models/checkpoints/push
T=studies/push/tasks/push_tasks_seed5151.yaml
{
  for seed in 0 1; do
    for model in push_sepn push_sepn_ja; do
      for cond in push push_noisy; do
        echo "--controller learned --model $M/$model.pt --servo seed=$seed pose_jitter=1e-6 --tasks $T --config diagrams/$cond.yaml --out $OUT/seed5151_${model}_${cond}_seed$seed"
      done
    done
  done
  for cond in push push_noisy; do
    echo "--controller scripted --tasks $T --config diagrams/$cond.yaml --out $OUT/seed5151_scripted_${cond}"
  done
} | xargs -P 2 -I{} sh -c 'python -m sepn_drake.experiments.push_loop {} > /dev/null'
