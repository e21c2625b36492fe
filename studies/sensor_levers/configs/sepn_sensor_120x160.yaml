# The 120x160-input lever of issue 17: configs/sepn_sensor.yaml's recipe on the recording
# of diagrams/sim_120x160.yaml (the same 240x320 sensor, each model pixel a 2x2 area
# average), on a schedule short enough for one session. Its 60x80 twin,
# sepn_sensor_short.yaml (beside it), trains the same schedule on the same motions (the
# first six shards of diagrams/sim.yaml's recording), so the two differ in the input alone.
# Privileged labels at training time: link poses (link_pose_weight).
base: sepn_sensor_short.yaml
model:
  height: 120
  width: 160
