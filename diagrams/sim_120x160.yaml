# The model at 120x160 over diagrams/sim.yaml: each pixel the area average of 2x2 of the
# 240x320 sensor pixels.
base: sim.yaml
camera:
  width: 160
  height: 120
