# The CPU default for the SE3-Net baselines (beyond the paper): configs/train_cpu.yaml plus
# the mask-label cross-entropy (losses.mask_label_loss), the SE3-Net's analog of the
# SE3-Pose-Nets' link-pose grounding (its masks are its only structured output). With
# train_cpu.yaml alone, 6k iterations of SE3-Nets and flow nets never left the zero-flow
# solution (flow error 2.19 / 2.21 against 2.22 for zero flow; docs/results.md): the
# normalised 3D loss weighs a static pixel ~1000x more than a moving one, and with
# near-uniform masks and identity deltas nothing breaks the symmetry. 4k iterations (time).
model:
  channels: narrow
  num_parts: 8
  height: 60
  width: 80
  masks: power
iterations: 4000
batch_size: 16
learning_rate: 0.001
weight_decay: 0.0001
lr_milestones: [3000]
lr_decay: 0.3
consistency_weight: 1000.0
grounding_weight: 0.0
link_pose_weight: 1.0
link_pose_length: 0.1
mask_label_weight: 1.0
consistency_trains_transition: true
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
