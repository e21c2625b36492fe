# The object scene (push.yaml) with the noisy sensor of noisy.yaml: depth noise and
# dropout, a camera-pose jitter per task, late and noisy commands (sepn_drake.sim.noise).
# Ground truth (the box's and the links' poses, joint angles) stays exact. Holds only what
# it changes; the noise block is noisy.yaml's.
base: push.yaml
recording:
  seed: 1000                  # other shards than push.yaml's
  noisy_copy: false           # the recording itself is noisy (a noisy copy is refused)
noise:
  enabled: true
  command_latency_frames: 1   # commands reach the arm one frame (1/30 s) late
  velocity_noise_sigma: 0.02  # rad/s Gaussian noise on every command that reaches the arm
