# The noisy-sensor condition over diagrams/sim.yaml, standing in for the paper's "real"
# rows: depth noise and dropout and a camera-pose jitter with sim.yaml's noise parameters,
# plus late and noisy commands (sepn_drake.sim.noise). Ground truth (link poses, part
# labels, joint angles) stays exact. Recording and servoing use it alike.
base: sim.yaml
recording:
  seed: 1000                  # other shards than sim.yaml's
  noisy_copy: false           # the recording itself is noisy
noise:
  enabled: true
  command_latency_frames: 1   # commands reach the arm one frame (1/30 s) late
  velocity_noise_sigma: 0.02  # rad/s Gaussian noise on every command that reaches the arm
