# The depth-only SE3-Pose-Net recipe (issue 9), over configs/train_cpu.yaml. Beyond it:
# - a keypoint pose head (models.KeypointHead): spatial soft-argmax 3D keypoints from the
#   1/4-resolution encoder maps join the 1x2-cell bottleneck, so the small forearm and
#   wrist links can be placed precisely;
# - the noisy sensor as augmentation: half the training pairs get diagrams/noisy.yaml's
#   depth noise, dropout and camera jitter (dataset.FramePairDataset); validation stays
#   clean;
# Same 16k iterations and schedule as the shipped fc model, for a like-for-like row.
model:
  pose_head: keypoints
  keypoints: 32
depth_noise_fraction: 0.5
depth_noise:                 # as diagrams/noisy.yaml's noise section
  enabled: true
# Measured with the optimiser and beta of its time (configs/train_cpu_adam_l2.yaml).
optimizer: adam
loss_beta: 0.001
