#!/bin/bash
# The push study's servo sweeps (studies/push/README.md), two at a time on two cores.
# Usage: studies/push/sweeps.sh OUT  (from the repository root; the models in
# models/checkpoints/push/). Every line is one resumable sweep (experiments.push_loop).
set -euo pipefail
OUT=${1:-outputs/push}
M=models/checkpoints/push
run() { python -m sepn_drake.experiments.push_loop "$@" > /dev/null; }
export -f run
{
  for model in push_sepn push_sepn_ja; do
    for seed in 0 1; do
      for cond in push push_noisy; do
        echo "--controller learned --model $M/$model.pt --servo seed=$seed pose_jitter=1e-6 --tasks diagrams/push_tasks.yaml --config diagrams/$cond.yaml --out $OUT/${model}_${cond}_seed$seed"
      done
    done
    echo "--controller learned --model $M/$model.pt --tasks diagrams/push_tasks_dev_seed8.yaml --out $OUT/${model}_dev"
  done
  echo "--controller scripted --tasks diagrams/push_tasks.yaml --config diagrams/push_noisy.yaml --out $OUT/scripted_test_noisy"
  echo "--controller scripted --tasks diagrams/push_tasks_dev_seed8.yaml --config diagrams/push_noisy.yaml --out $OUT/scripted_dev_noisy"
  echo "--controller oracle --tasks diagrams/push_tasks.yaml --out $OUT/oracle_test"
} | xargs -P 2 -I{} bash -c 'run {}'
