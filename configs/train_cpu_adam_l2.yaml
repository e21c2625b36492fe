# The CPU default before the baselines learned, over configs/train_cpu.yaml, kept as the
# ablation: Adam with L2 weight decay and the paper's beta = 1 mm. The shipped SE3-Pose-
# Nets were trained so; SE3-Nets (without mask labels) and flow nets never left zero flow
# with it (docs/results.md).
optimizer: adam
loss_beta: 0.001
