# The 120x160-input lever of issue 17: configs/sepn_sensor.yaml's recipe on the recording
# of diagrams/sim_120x160.yaml (the same 240x320 sensor, each model pixel a 2x2 area
# average), on a schedule short enough for one session. Its 60x80 twin,
# sepn_sensor_short.yaml (beside it), trains the same schedule on the same motions (the
# first six shards of diagrams/sim.yaml's recording), so the two differ in the input alone.
# Privileged labels at training time: link poses (link_pose_weight).
model:
  height: 120
  width: 160
iterations: 3000
lr_milestones: [2000, 2600]
depth_noise_fraction: 0.5
select_by: pose_resolution
select_from: 1500             # half the run, as configs/sepn_sensor.yaml
num_workers: 0
