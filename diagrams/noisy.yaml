# The noisy-sensor condition (the paper's "real" rows; there is no real robot here), over
# diagrams/sim.yaml: a structured-light depth model, dropped pixels at depth edges and at
# random, camera-pose jitter between trajectories, one frame of command latency and
# velocity noise. Ground truth (link poses, part labels, joint angles) stays exact. The
# same file drives servoing in the noisy condition. Units: metres, radians, seconds.
recording:
  seed: 1000                  # shard i is seeded by (seed, i); differs from sim.yaml
noise:                        # sepn_drake.sim.noise
  enabled: true
  depth_sigma_base: 0.0012    # sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 m (published Kinect fit)
  depth_sigma_quadratic: 0.0019
  depth_sigma_offset: 0.4
  edge_threshold: 0.03        # m of depth span in a 3x3 window that makes a depth edge
  edge_dropout: 0.5           # probability an edge pixel reads no depth
  random_dropout: 0.01        # probability any pixel reads no depth
  camera_position_sigma: 0.005  # m, camera-pose jitter drawn once per trajectory
  camera_rotation_sigma: 0.005  # rad
  command_latency_frames: 1   # commands reach the arm one frame (1/30 s) late
  velocity_noise_sigma: 0.02  # rad/s Gaussian noise on every command that reaches the arm
