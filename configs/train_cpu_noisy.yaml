# Fine-tunes a configs/train_cpu.yaml model for the noisy sensor (beyond the
# paper, which trained a separate model on its real data): half the training pairs get
# diagrams/noisy.yaml's depth model (axial noise, dropped edge and random pixels) on
# loading; validation stays clean, so best.pt is still chosen on clean data. Set
# init_from to the run to fine-tune (the README's pipeline: runs/sepn/best.pt).
model:
  channels: narrow
  num_parts: 8
  height: 60
  width: 80
  masks: power
iterations: 5000
batch_size: 16
learning_rate: 0.0003
weight_decay: 0.0001
lr_milestones: [3000, 4000]
lr_decay: 0.3
consistency_weight: 1000.0
grounding_weight: 0.0
link_pose_weight: 1.0
link_pose_length: 0.1
consistency_trains_transition: true
depth_noise_fraction: 0.5
depth_noise:                 # as diagrams/noisy.yaml's noise section
  enabled: true
  depth_sigma_base: 0.0012
  depth_sigma_quadratic: 0.0019
  depth_sigma_offset: 0.4
  edge_threshold: 0.03
  edge_dropout: 0.5
  random_dropout: 0.01
init_from: runs/sepn/best.pt
frame_step: 2
num_workers: 1
val_every: 1000
val_batches: 20
checkpoint_every: 1000
log_every: 50
seed: 0
# bf16 autocast for the convolutions + channels-last (AMX); heads and SE(3) stay fp32.
precision: bf16
channels_last: true
threads: 1
device: auto
