# Fine-tunes the shipped depth-only SE3-Pose-Net (fc pose head, 16k iterations of
# configs/train_cpu.yaml) for 8k more iterations with the noisy sensor as augmentation:
# half the training pairs get diagrams/noisy.yaml's depth noise, dropout and camera jitter;
# validation stays clean. The "longer training + noise" row of the issue-9 ablation.
iterations: 8000
learning_rate: 0.0003
lr_milestones: [5000, 7000]
depth_noise_fraction: 0.5
depth_noise:                 # as diagrams/noisy.yaml's noise section
  enabled: true
init_from: models/checkpoints/sepn_cpu_60x80.pt
# Measured with the optimiser and beta of its time (configs/train_cpu_adam_l2.yaml).
optimizer: adam
loss_beta: 0.001
