#!/usr/bin/env bash
# The finisher's rates by the rate rule (eight sweeps a task set and condition), on the 11
# and on seven sets of other seeds (5151, 6262 from issue 33; 7171, 8282 fixed before any
# sweep of this study), clean and noisy, with the goal-relative estimator (kept: it added
# successes on the development sets with the finisher in). Resumable: rerun to finish.
# Then the same sets with the finisher off (fp32 and one jitter seed), for the comparison.
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${1:-outputs/own_moves}
sets="diagrams/tasks.yaml studies/wrist/tasks/tasks_seed4242.yaml studies/wrist/tasks/tasks_seed77.yaml
      studies/wrist/tasks/tasks_seed303.yaml studies/goal_relative/tasks/tasks_seed5151.yaml
      studies/goal_relative/tasks/tasks_seed6262.yaml studies/own_moves/tasks/tasks_seed7171.yaml
      studies/own_moves/tasks/tasks_seed8282.yaml"
model=models/checkpoints/wrist/sepn_relative100.pt
estimator="goal_relative.checkpoint=models/checkpoints/goal_relative/goal_relative.pt goal_relative.links=4"
# shellcheck disable=SC2086
python studies/wrist/rate.py --model $model --tasks $sets --conditions sim noisy --workers 2 \
    --servo $estimator --out "$out/rate"
# shellcheck disable=SC2086
python studies/wrist/rate.py --model $model --tasks $sets --conditions sim noisy --workers 2 \
    --variants fp32 fp32_j1 --servo $estimator own_moves.enabled=false --out "$out/rate_off"
