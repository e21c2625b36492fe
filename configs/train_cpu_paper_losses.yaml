# The first CPU recipe (the paper's losses, a centroid grounding, gamma = 1000), over
# configs/train_cpu.yaml, kept as the ablation: its model could not see the wrist and
# servoed 0 of 11 tasks (docs/results.md). 40k iterations. The paper's gamma = 10 with a
# short run collapsed the pose space to constants; gamma = 1000, a larger learning rate
# with step decay and a centroid grounding loss did not.
iterations: 40000
lr_milestones: [28000, 36000]
grounding_weight: 10.0
link_pose_weight: 0.0
consistency_trains_transition: false
val_every: 2000
# Measured with the optimiser and beta of its time (configs/train_cpu_adam_l2.yaml).
optimizer: adam
loss_beta: 0.001
