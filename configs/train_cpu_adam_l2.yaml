# The ablation of the optimiser, over configs/train_cpu.yaml: Adam with L2 weight decay and
# the paper's beta = 1 mm, which the shipped SE3-Pose-Nets were trained with; SE3-Nets
# (without mask labels) and flow nets never leave zero flow with it (docs/results.md).
base: train_cpu.yaml
optimizer: adam
loss_beta: 0.001
