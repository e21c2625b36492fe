# The object scene: sim.yaml's arm and camera, with a box on a table that the arm pushes
# (sepn_drake.sim.object_scene). Holds only what it changes.
base: sim.yaml
arm:
  initial_positions: [0.75, -0.5, 0.0, 1.3, 0.0, 0.5, 0.0]  # the gripper above the table
object:
  size: [0.08, 0.08, 0.08]    # m, a box
  mass: 0.3                   # kg
  friction: 0.5               # against the arm's links and gripper
  region_center: [0.68, -0.3] # where each trajectory or task places it (x, y on the table)
  region_half_range: [0.14, 0.1]
  yaw_range: [-0.6, 0.6]      # rad
  push_fraction: 0.85         # of the recorded motions, the rest today's (data.motions)
  push_distance: [0.05, 0.15] # m past the contact
  push_speed: 0.1             # m/s while pushing
  approach_speed: 0.45        # m/s on the way to the contact
  table:
    center: [0.68, -0.3]
    size: [0.7, 0.6]
    top_z: -0.2
    thickness: 0.05
    friction: 0.4
recording:
  trajectory_frames: 300      # 10 s: the box is placed anew for each trajectory
  trajectories_per_shard: 8
