# Lever: no fold in the pose space (losses.link_metric_loss, privileged link poses): any
# two frames of a batch keep their relative rotations at least 0.8 times as far apart as the
# true ones. finetune.yaml plus the metric hinge.
init_from: models/checkpoints/table1_sensor/sepn.pt
iterations: 4000
learning_rate: 0.0003
lr_milestones: [3000]
depth_noise_fraction: 0.5
num_workers: 0
data_cache: true
val_every: 500
checkpoint_every: 500
select_by: pose_resolution
link_metric_weight: 100.0
link_metric_share: 0.8
