# The clean station at the paper's resolution, over diagrams/sim.yaml: a 240x320 depth
# camera (the same lens, scaled).
base: sim.yaml
camera:
  width: 320
  height: 240
