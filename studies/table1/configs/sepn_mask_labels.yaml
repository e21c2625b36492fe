# The SE3-Pose-Net segmentation run with part labels, over configs/train_cpu.yaml: the
# shipped depth-only SE3-Pose-Net fine-tuned with its masks also tied to the true part
# labels (losses.mask_label_loss; privileged simulator labels, training only).
base: ../../../configs/train_cpu.yaml
init_from: models/checkpoints/sepn_cpu_60x80.pt
iterations: 1500
lr_milestones: [1000]
mask_label_weight: 1.0
data_cache: false              # as its recorded runs read the pairs (the same batches; the record's times)
