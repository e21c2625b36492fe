# The CPU default (60x80, narrow): the recipe of the shipped models, with link-pose
# grounding beyond the paper. About 40 minutes here at ~7 iterations/s (1 thread, bf16).
# Loaded into sepn_drake.learning.training.TrainConfig; scripts/train.py --model sets model.kind.
#
# Why: with the paper's losses alone (configs/train_cpu_paper_losses.yaml, gamma = 1000 and a
# centroid grounding) the learned pose space could not see the wrist (sensitivity
# 0.07-0.16 for w0 and w2) and servoed 0 of 11 tasks (docs/results.md). Here pose channels
# 1..7 are also tied to the links' true camera-frame poses, which the recorder stores
# (losses.link_pose_loss); the encoder still sees only the point cloud (and joint angles
# for +JA). The centroid grounding is off: link origins are not mask centroids.
# The consistency loss also trains the transition net: with the original's detached
# deltas, a first run here left mask channel k carrying another link's motion than pose
# channel k, and the transition predicted the next poses no better than "no motion"
# (transition_skill ~0), so Gauss-Newton steered by a meaningless Jacobian.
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
# Decoupled weight decay, and beta = 1 cm in the normalised 3D loss (the paper: 1 mm). With
# Adam's L2 and beta = 1 mm the baselines never left zero flow: L2 cut their weakly driven
# control paths off, and a static pixel weighed 6x a 1 cm-moving one (docs/results.md).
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
num_workers: 1
val_every: 1000
val_batches: 20
checkpoint_every: 1000
log_every: 50
seed: 0
# auto: bf16 autocast + channels-last where the CPU has bf16 matrix units (AMX), fp32
# elsewhere (bf16 is emulated and ~5x slower there); heads and SE(3) always run in fp32.
precision: auto
threads: 1
device: auto
