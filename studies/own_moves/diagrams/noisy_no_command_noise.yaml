# The noisy station without its command noise (the frame of latency kept).
base: ../../../diagrams/noisy.yaml
noise:
  velocity_noise_sigma: 0.0
