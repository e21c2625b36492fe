# Longer training (the issue-9 ablation's first lever): the shipped depth-only
# SE3-Pose-Net (fc pose head, 16k iterations of configs/train_cpu.yaml, whose w0 rotation
# error was still falling) trained 10k iterations more on the same clean data, the
# learning rate restarted at 3e-4 and stepped down. Over configs/train_cpu.yaml.
iterations: 10000
learning_rate: 0.0003
lr_milestones: [6000, 8500]
init_from: models/checkpoints/sepn_cpu_60x80.pt
# Measured with the optimiser and beta of its time (configs/train_cpu_adam_l2.yaml).
optimizer: adam
loss_beta: 0.001
