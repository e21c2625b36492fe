# The paper's scale: 240x320, wide encoder, 100k iterations, Adam lr 1e-4 (x0.1 after 75k),
# batch 16, gamma = 10 (Byravan et al. 2018, Sec. III-IV; ../shared/notes/original-implementation.md).
# For GPUs. Loaded into sepn_drake.training.TrainConfig; --model sets model.kind.
model:
  channels: wide
  num_parts: 8
  height: 240
  width: 320
  masks: power
iterations: 100000
batch_size: 16
learning_rate: 0.0001
weight_decay: 0.0001
lr_milestones: [75000]
lr_decay: 0.1
consistency_weight: 10.0
frame_step: 2
num_workers: 4
val_every: 2000
val_batches: 50
checkpoint_every: 2000
log_every: 50
seed: 0
precision: fp32
channels_last: false
threads: 0
device: auto
