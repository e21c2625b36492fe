# The flow nets' control-fusion lever (issue 19), over configs/table1_sensor.yaml's
# recipe: the control also scales and shifts every decoder map, not only the 1x2-cell
# bottleneck at 60x80.
base: table1_sensor.yaml
model:
  control_fusion: every_scale
