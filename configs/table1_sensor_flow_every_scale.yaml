# The flow nets' control-fusion lever (issue 19), over configs/table1_sensor.yaml's
# recipe: the control also scales and shifts every decoder map, not only the 1x2-cell
# bottleneck at 60x80.
model:
  control_fusion: every_scale
iterations: 10000
lr_milestones: [7000, 8800]
depth_noise_fraction: 0.5
num_workers: 0
