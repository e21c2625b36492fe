# The CPU default (60x80, narrow encoder) and the root of the training configs: every
# other names its base (base: train_cpu.yaml, or a config over it) and holds only what it
# changes. The recipe of the shipped models; beyond the paper, pose channels 1..7 are tied
# to the links' true camera-frame poses (losses.link_pose_loss; the encoder still sees
# only the point cloud, plus joint angles for +JA) and the consistency loss also trains
# the transition net. Why: docs/results.md ("How the recipe
# was found"). Loaded into sepn_drake.learning.train_config.TrainConfig; scripts/train.py
# --model sets model.kind.
model:
  channels: narrow
  num_parts: 8
  height: 60
  width: 80
  masks: power
iterations: 16000
batch_size: 16
learning_rate: 0.001
weight_decay: 0.0001
# AdamW (decoupled weight decay) and beta = 1 cm in the normalised 3D loss (the paper:
# Adam and 1 mm, under which the baselines never leave zero flow; docs/results.md).
optimizer: adamw
loss_beta: 0.01
lr_milestones: [11000, 14000]
lr_decay: 0.3
consistency_weight: 1000.0
grounding_weight: 0.0
link_pose_weight: 1.0
link_pose_length: 0.1
consistency_trains_transition: true
frame_step: 2
# The pairs from the data's frame cache (data/frame_cache.py: the shards' values
# uncompressed and memory-mapped, ~20 GB for the 120k recording; scripts/train.py builds
# it where missing) with one loader worker: the same batches as from the shards, a Table
# I recipe step waiting ~0.03 of its time for them instead of ~0.4 (where no core is free
# for the worker, num_workers: 0 steps faster: docs/benchmarks.md).
data_cache: true
num_workers: 1
val_every: 1000
val_batches: 20
checkpoint_every: 1000
log_every: 50
seed: 0
# auto: bf16 autocast + channels-last where the CPU has bf16 matrix units, fp32 elsewhere
# (emulated bf16 is slower); heads and SE(3) always run in fp32.
precision: auto
threads: 1
device: auto
