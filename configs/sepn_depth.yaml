# The depth-only SE3-Pose-Net recipe, over configs/train_cpu_adam_l2.yaml (the optimiser
# and beta its results were measured with): a keypoint pose head (models.KeypointHead:
# spatial soft-argmax 3D keypoints from the 1/4-resolution encoder maps join the
# bottleneck, to place the small forearm and wrist links precisely), and the noisy sensor
# as augmentation (half the training pairs get the depth noise, dropout and camera jitter
# of depth_noise, diagrams/noisy.yaml's model; validation stays clean). The base's 16k
# iterations and schedule.
base: train_cpu_adam_l2.yaml
model:
  pose_head: keypoints
depth_noise_fraction: 0.5
