# The ablation of the losses, over configs/train_cpu_adam_l2.yaml (the optimiser and beta
# its results were measured with): the paper's losses with a centroid grounding and
# gamma = 1000, 40k iterations. Its model cannot see the wrist and servos 0 of 11 tasks
# (docs/results.md, which also says why gamma = 1000 and the grounding).
base: train_cpu_adam_l2.yaml
iterations: 40000
lr_milestones: [28000, 36000]
grounding_weight: 10.0
link_pose_weight: 0.0
consistency_trains_transition: false
val_every: 2000
