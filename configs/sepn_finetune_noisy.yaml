# Longer training with the noisy sensor as augmentation, over configs/train_cpu_adam_l2.yaml
# (the optimiser and beta its results were measured with): the shipped depth-only
# SE3-Pose-Net (models/checkpoints/sepn_cpu_60x80.pt) trained 8k iterations more, half the
# training pairs given the depth noise, dropout and camera jitter of depth_noise
# (diagrams/noisy.yaml's model); validation stays clean.
base: train_cpu_adam_l2.yaml
iterations: 8000
learning_rate: 0.0003
lr_milestones: [5000, 7000]
depth_noise_fraction: 0.5
init_from: models/checkpoints/sepn_cpu_60x80.pt
