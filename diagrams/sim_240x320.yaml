# The clean simulated station at the paper's resolution (240x320 depth camera, side view of the right arm).
# Loaded with sepn_drake.config.load_station_config(); every key is a field of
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
  time_step: 0.002            # MultibodyPlant discrete step
  kp: [800.0, 800.0, 500.0, 500.0, 200.0, 200.0, 100.0]  # PD gains s0..w2
  kd: [60.0, 60.0, 30.0, 30.0, 10.0, 10.0, 5.0]
  command_period: 0.002       # velocity-command integrator period
  initial_positions: [0.75, -0.3, 0.0, 1.3, 0.0, 0.5, 0.0]
camera:
  width: 320
  height: 240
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
