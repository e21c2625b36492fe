# diagrams/noisy.yaml's noisy sensor with diagrams/sim_120x160.yaml's 120x160 model image:
# for servoing the 120x160 models under noise.
base: ../../../diagrams/noisy.yaml
camera:
  width: 160
  height: 120
