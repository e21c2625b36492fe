# The paper's recipe at its scale, over configs/train_cpu.yaml: 240x320, wide encoder,
# 100k iterations, lr 1e-4 (x0.1 after 75k), batch 16, gamma = 10, no grounding beyond the
# paper (Byravan et al. 2018, Sec. III-IV); the optimiser is the base's AdamW (the paper's
# is Adam). For GPUs.
base: train_cpu.yaml
model:
  channels: wide
  height: 240
  width: 320
iterations: 100000
learning_rate: 0.0001
lr_milestones: [75000]
lr_decay: 0.1
consistency_weight: 10.0
link_pose_weight: 0.0
consistency_trains_transition: false
num_workers: 4
val_every: 2000
val_batches: 50
checkpoint_every: 2000
threads: 0
