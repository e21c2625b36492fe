# The wrist study's control run, over configs/table1_sensor.yaml: the Table I depth-only
# SE3-Pose-Net (that recipe, 9000 iterations) trained 4000 iterations more with its own
# recipe and nothing new, so that each lever below is measured against more training
# alone. Every lever config is this file (its base:) plus its one change.
base: ../../../configs/table1_sensor.yaml
init_from: models/checkpoints/table1_sensor/sepn.pt
iterations: 4000
learning_rate: 0.0003
lr_milestones: [3000]
num_workers: 0                 # as its recorded runs (three to six sharing the two cores)
val_every: 500
checkpoint_every: 500
# best.pt by pose resolution near the development set's goals (tasks_dev_seed8), never
# by the 11 tasks
select_by: pose_resolution
