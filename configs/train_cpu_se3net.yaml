# The SE3-Net baselines' recipe, over configs/train_cpu_adam_l2.yaml (the optimiser and
# beta its results were measured with; beyond the paper): the mask-label cross-entropy
# (losses.mask_label_loss), the SE3-Net's analog of the SE3-Pose-Nets' link-pose grounding
# (its masks are its only structured output); without it SE3-Nets do not leave the
# zero-flow solution (docs/results.md).
base: train_cpu_adam_l2.yaml
iterations: 4000
lr_milestones: [3000]
mask_label_weight: 1.0
