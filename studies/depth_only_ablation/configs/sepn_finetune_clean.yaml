# Longer training, over configs/train_cpu_adam_l2.yaml (the optimiser and beta its results
# were measured with): the shipped depth-only SE3-Pose-Net
# (models/checkpoints/sepn_cpu_60x80.pt, 16k iterations of the base) trained 10k
# iterations more on the same clean data, the learning rate restarted at 3e-4 and stepped
# down.
base: ../../../configs/train_cpu_adam_l2.yaml
iterations: 10000
learning_rate: 0.0003
lr_milestones: [6000, 8500]
init_from: models/checkpoints/sepn_cpu_60x80.pt
data_cache: false              # as its recorded runs read the pairs (the same batches; the record's times)
