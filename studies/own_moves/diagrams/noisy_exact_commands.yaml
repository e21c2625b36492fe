# The noisy station with its commands exact (no command noise, no latency): depth noise,
# dropout and camera jitter only. Tells what the command channel costs the finisher.
base: ../../../diagrams/noisy.yaml
noise:
  command_latency_frames: 0
  velocity_noise_sigma: 0.0
