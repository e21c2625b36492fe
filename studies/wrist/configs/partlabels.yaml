# Lever: part labels on the sensor's data (losses.mask_label_loss, privileged part
# labels): finetune.yaml plus the masks' cross-entropy against the true parts.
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
mask_label_weight: 1.0
