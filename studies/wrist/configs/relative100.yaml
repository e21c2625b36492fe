# Lever (stronger): each joint's rotation counted once (losses.relative_link_loss, privileged link
# poses): finetune.yaml plus the relative-rotation grounding.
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
link_relative_weight: 100.0
