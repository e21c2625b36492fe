# The clean simulated station (CPU default: 60x80 depth camera, side view of the right arm),
# the root of every other station config, which names its base (base: sim.yaml, or a
# config over it) and holds only what it changes. Loaded with
# sepn_drake.config.load_station_config(); every key is a field of
# sepn_drake.config.StationConfig (unknown keys are errors). Units: metres, radians, seconds.
model:
  decimate: true              # false renders Rethink's full ~340k-triangle meshes (~7x slower)
  target_triangles: 30000     # triangle budget over all visual geometry when decimating
  min_triangles_per_mesh: 600 # small parts (fingers) are never cut below this
  nominal_positions:          # where the joints that do not move are welded
    left_s0: -1.0             # the left arm is tucked, behind the torso
    left_s1: -2.07
    left_e0: 3.0
    left_e1: 2.55
    left_w0: 0.0
    left_w1: 0.01
    left_w2: 0.0
  cache_dir: ''               # '' = $SEPN_DRAKE_CACHE or ~/.cache/sepn_drake
arm:
  time_step: 0.004            # MultibodyPlant discrete step
  kp: [800.0, 800.0, 500.0, 500.0, 200.0, 200.0, 100.0]  # PD gains s0..w2
  kd: [60.0, 60.0, 30.0, 30.0, 10.0, 10.0, 5.0]
  command_period: 0.004       # velocity-command integrator period
  initial_positions: [0.75, -0.3, 0.0, 1.3, 0.0, 0.5, 0.0]
camera:
  width: 80                   # the model's input: each pixel the area average of 4x4
  height: 60                  # sensor pixels (sepn_drake.sim.resize)
  sensor_width: 320           # the depth sensor renders (and is noisy) at the paper's
  sensor_height: 240          # 240x320; 0 = at the model's size, one ray a pixel
  reference_width: 640        # the original simulated camera, scaled to width x height
  reference_height: 480
  reference_focal: 589.366
  reference_center: [320.5, 240.5]
  position: [0.55, -1.35, 0.15]   # on the robot's right, ~1.1 m from the arm
  target: [0.5, -0.26, 0.15]
  up: [0.0, 0.0, 1.0]
  depth_range: [0.1, 6.0]
  fps: 30.0
room:
  include: true
  floor_z: -0.93
  back_wall_y: 0.9
sampling:                     # configurations the data is drawn from (uniform, clipped)
  center: [0.75, -0.3, 0.0, 1.3, 0.0, 0.5, 0.0]
  half_range: [0.35, 0.35, 0.5, 0.45, 0.8, 0.6, 1.2]
motions:                      # sepn_drake.data.motions: whole-arm IK moves and babbling
  whole_arm_fraction: 0.5     # half the motions go to IK end-effector targets
  single_joint_fraction: 0.3  # of the babbling motions, this many drive one joint
  joint_weights: [1.0, 1.0, 1.0, 1.0, 1.5, 1.5, 1.5]  # how often s0..w2 are babbled
  babble_speed: [0.5, 1.5]    # rad/s, times speed_scale (original: x1.25 joints 3-4, x1.5 5-6)
  speed_scale: [1.0, 1.0, 1.0, 1.25, 1.25, 1.5, 1.5]
  ramp_time: 1.0              # s, velocity ramps of babbling
  babble_duration: [2.0, 3.5] # s
  whole_arm_speed: 1.0        # rad/s peak joint speed of minimum-jerk moves
  whole_arm_min_duration: 1.0 # s
  velocity_limit_fraction: 0.9
  target_margin_px: 2.0       # end-effector targets project this far inside the image
recording:                    # sepn_drake.data.recording: 30 Hz (camera.fps) HDF5 shards
  seed: 0                     # shard i is seeded by (seed, i)
  trajectory_frames: 600      # 20 s from one random reset pose
  trajectories_per_shard: 4   # 2400 frames a shard
  compression_level: 4        # gzip
  noisy_copy: true            # also store each frame as the noisy sensor reads it (augmentation)
noise:                        # sepn_drake.sim.noise: off here; noisy.yaml turns it on
  enabled: false
  depth_sigma_base: 0.0012    # sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 m (published Kinect fit)
  depth_sigma_quadratic: 0.0019
  depth_sigma_offset: 0.4
  edge_threshold: 0.03        # m of depth span in a 3x3 window that makes a depth edge
  edge_dropout: 0.5           # probability an edge pixel reads no depth
  random_dropout: 0.01        # probability any pixel reads no depth
  camera_position_sigma: 0.005  # m, camera-pose jitter drawn once per trajectory or task
  camera_rotation_sigma: 0.005  # rad
  command_latency_frames: 0   # frames a command takes to reach the arm
  velocity_noise_sigma: 0.0   # rad/s Gaussian noise on every command that reaches the arm
