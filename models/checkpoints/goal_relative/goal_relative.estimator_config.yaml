# The settings models/checkpoints/goal_relative/goal_relative.pt was trained with, as the
# checkpoint itself records them (python -m sepn_drake.learning.goal_relative; commands in
# models/checkpoints/README.md). Data folders are the training machine's.
model_config:
  kind: goal_relative
  height: 60
  width: 80
  channels:
  - 8
  - 24
  - 48
  - 96
  - 128
  hidden: 256
  depth_offset: 1.1
  diff_scale: 50.0
  diff_clip: 5.0
  fine_scale: 500.0
  fine_clip: 3.0
train_settings:
  iterations: 5000
  batch: 64
  lr: 0.002
  weight_decay: 0.0001
  goal_share: 0.5
  far_deg: 10.0
  far_weight: 0.3
  target_clip: 6.0
  seed: 0
  threads: 2
  chunks: 60
  dev_chunks: 2
  log_every: 500
data:
  train:
  - /work/data/pairs_sim
  - /work/data/pairs_noisy
  dev:
  - /work/data/pairs_sim_dev
  - /work/data/pairs_noisy_dev
  goals: 3000
privileged_labels:
- link poses in the camera frame (targets)
- joint angles (targets)
torch_version: 2.13.0+cpu
iteration: 5000
