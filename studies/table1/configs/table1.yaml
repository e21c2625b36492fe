# Table I's like-for-like budget, over configs/train_cpu.yaml: every one of the six models
# trains on the same data for the same iterations with the same optimiser and losses.
# Only the SE3-Pose-Nets have poses, so only they get the base's link-pose grounding.
base: ../../../configs/train_cpu.yaml
iterations: 6000
lr_milestones: [4000, 5200]
data_cache: false              # as its recorded runs read the pairs (the same batches; the record's times)
