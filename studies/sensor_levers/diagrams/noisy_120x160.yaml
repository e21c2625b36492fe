# diagrams/noisy.yaml's noisy sensor with diagrams/sim_120x160.yaml's 120x160 model image,
# over diagrams/sim.yaml: for servoing the 120x160 models under noise.
recording:
  seed: 1000                  # other shards than sim.yaml's
  noisy_copy: false           # the recording itself is noisy
camera:
  width: 160
  height: 120
noise:
  enabled: true
  command_latency_frames: 1   # commands reach the arm one frame (1/30 s) late
  velocity_noise_sigma: 0.02  # rad/s Gaussian noise on every command that reaches the arm
