# An SE3-Pose-Net whose masks are also tied to the true part labels (losses.mask_label_loss,
# privileged simulator labels, training only), over configs/train_cpu.yaml: the
# segmentation row "with labels" of docs/results.md. Short: labels segment quickly.
iterations: 3000
lr_milestones: [2000, 2600]
mask_label_weight: 1.0
