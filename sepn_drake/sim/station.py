"""The Baxter station: right arm, depth camera, velocity commands, ground-truth outputs.

``make_station(config)`` returns a Diagram in the style of ``MakeHardwareStation``. Its
exported ports:

==================================  ====  ===============================================
port                                 dir   value
==================================  ====  ===============================================
``baxter.velocity_command``          in    7 joint velocities (rad/s), s0..w2
``baxter.position_commanded``        out   7 integrated, clamped position commands (rad)
``baxter.position_measured``         out   7 joint positions (rad)
``baxter.velocity_measured``         out   7 joint velocities (rad/s)
``baxter.link_poses_in_camera``      out   (7, 4, 4) poses of links s0..w2 in the camera
``object.pose_in_camera``            out   (4, 4) the box's pose in the camera (only with
                                           an ``object:`` in the config)
``sensor.depth_image``               out   ImageDepth32F at the sensor's resolution, metres
                                           (0 near or dropped, inf far), noisy when noise is on
``sensor.label_image``               out   ImageLabel16I, render label = body index
``sensor.part_image``                out   (H, W) uint8 part ids at the sensor's resolution
``camera.point_cloud_image``         out   (3, h, w) float32 XYZ in the camera frame, 0 = none:
                                           the model's input, the area average of valid
                                           sensor points (``sim.resize``)
``camera.depth_image``               out   ImageDepth32F (h, w), z of those points, 0 = none
``camera.part_image``                out   (h, w) uint8 majority part, 0 background, 1..7 links,
                                           8 the object (where there is one)
``camera.part_share``                out   (h, w) float32 the majority part's share
``camera.part_moments``              out   (P, 4, h, w) float32 per-part shares and point
                                           sums, for exact flow at the model's resolution
``camera.pose``                      out   RigidTransform X_WC of the camera
``plant.body_poses``                 out   poses of every body in the world
``query_object``                     out   SceneGraph's query object
==================================  ====  ===============================================

It is built in three parts, each in its module: the plant with the arm (``sim.arm``), the
command path (``sim.command_path``) and the camera path (``sim.camera_path``). This module
wires them into the station and holds what sets and reads a built station's state; every
name a caller imports from ``sepn_drake.sim.station`` is still importable here.
"""

from __future__ import annotations

import functools

import numpy as np
from pydrake.geometry import MeshcatVisualizer
from pydrake.systems.framework import DiagramBuilder

from ..config import (
    NUM_JOINTS,
    RIGHT_ARM_JOINTS,
    STATION_CHECKS,
    StationConfig,
    dump_yaml,
    station_config_from_yaml,
)
from . import object_scene
from .arm import (
    add_arm,
    arm_instance,
    arm_kinematics,
    arm_limits,
    arm_link_bodies,
    joint_limits,
    label_to_part_lookup,
    num_moving_parts,
    station_plant,
)
from .baxter_model import PART_NAMES
from .camera_path import (
    HIDDEN_JITTER_SIGMAS,
    LabelToPartImage,
    LinkPosesInCamera,
    add_camera_path,
    camera_geometry,
    hidden_fixed_bodies,
    jitter_camera,
    remove_hidden_bodies_from_renders,
)
from .command_path import VelocityCommandIntegrator, add_command_path, command_in_frame

# The builders under the names the push oracle's plant model (experiments.push_oracle)
# imports them by.
_add_arm, _add_command_path = add_arm, add_command_path

# Every name that callers import from here, the parts' included.
__all__ = [
    "HIDDEN_JITTER_SIGMAS", "MIN_LINK_PIXELS", "PART_NAMES", "WELL_IN_VIEW",
    "LabelToPartImage", "LinkPosesInCamera", "VelocityCommandIntegrator",
    "_add_arm", "_add_command_path", "arm_instance", "arm_kinematics", "arm_limits",
    "arm_link_bodies", "camera_geometry", "check_object_placement", "command_in_frame",
    "hidden_fixed_bodies", "jitter_camera", "joint_limits", "label_to_part_lookup",
    "link_pixel_counts", "make_station", "num_moving_parts", "object_placement_problem",
    "set_arm_positions", "set_noise_seeds", "station_plant", "well_in_view",
]

MIN_LINK_PIXELS = 5  # a link counts as in view with at least this many pixels


def make_station(config: StationConfig | None = None, meshcat=None, noise_seed: int = 0, *,
                 render_hidden_bodies: bool = True):
    """Builds the station Diagram (see the module docstring for its ports).

    With ``config.noise.enabled`` the diagram is the noisy sensor (depth noise and
    dropout, command latency and noise; ground-truth ports stay exact), seeded by
    ``noise_seed`` (``set_noise_seeds`` changes it in a Context).

    ``render_hidden_bodies=False`` leaves the bodies the camera never sees
    (``hidden_fixed_bodies``) out of the renders: the same images to float rounding, a
    cheaper render (14 of 40 geometries, ~18% of a 240x320 depth render;
    ``docs/station.md``). The servo builds its station so; recording keeps every body.
    """
    config = config or StationConfig()
    config.validate()
    check_object_placement(config)
    builder = DiagramBuilder()
    plant, scene_graph, instance = add_arm(builder, config)
    add_command_path(builder, config, plant, instance, noise_seed)
    add_camera_path(builder, config, plant, scene_graph, instance, noise_seed)
    builder.ExportOutput(plant.get_body_poses_output_port(), "plant.body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name("baxter_station")
    plant.SetDefaultPositions(instance, np.asarray(config.arm.initial_positions, float))
    if not render_hidden_bodies:
        # Off the model, before any caller makes a Context: every Context has them out.
        remove_hidden_bodies_from_renders(diagram, config)
    return diagram


def set_arm_positions(station, station_context, q) -> None:
    """Puts the arm at q (rad) at rest, with the position command equal to q and no
    command in flight.

    ``station_context`` is the station's own context (the root context when the station
    is the root system; otherwise ``station.GetMyMutableContextFromRoot(root)``).
    """
    q = np.asarray(q, float)
    lower, upper = joint_limits(station)
    if q.shape != (NUM_JOINTS,):
        raise ValueError(f"expected {NUM_JOINTS} joint positions, got shape {q.shape}.")
    if np.any(q < lower - 1e-9) or np.any(q > upper + 1e-9):
        bad = [RIGHT_ARM_JOINTS[i] for i in np.flatnonzero((q < lower) | (q > upper))]
        raise ValueError(f"joint positions {q.tolist()} leave the joint limits at {bad}.")
    plant = station_plant(station)
    plant_context = station.GetMutableSubsystemContext(plant, station_context)
    plant.SetPositions(plant_context, arm_instance(plant), q)
    plant.SetVelocities(plant_context, arm_instance(plant), np.zeros(NUM_JOINTS))
    integrator = station.GetSubsystemByName("velocity_integrator")
    integrator.set_positions(station.GetMutableSubsystemContext(integrator, station_context), q)
    if station.HasSubsystemNamed("command_channel"):
        channel = station.GetSubsystemByName("command_channel")
        channel.clear(station.GetMutableSubsystemContext(channel, station_context))


def set_noise_seeds(station, station_context, depth_seed: int, command_seed: int) -> None:
    """Seeds the noisy sensor's depth noise and command noise (nothing in a clean station)."""
    for name, seed in (("depth_noise", depth_seed), ("command_channel", command_seed)):
        if station.HasSubsystemNamed(name):
            system = station.GetSubsystemByName(name)
            system.set_seed(station.GetMutableSubsystemContext(system, station_context), seed)


def link_pixel_counts(station, station_context, q) -> np.ndarray:
    """Pixels of each link s0..w2 the camera sees with the arm at q."""
    set_arm_positions(station, station_context, q)
    parts = station.GetOutputPort("camera.part_image").Eval(station_context)
    return np.bincount(parts.ravel(), minlength=len(PART_NAMES) + 1)[1:]


# A task's ends and a goal of the training pairs keep every link this well in view.
WELL_IN_VIEW = 3 * MIN_LINK_PIXELS


def well_in_view(station, station_context, q) -> bool:
    """Whether the camera sees every link s0..w2 with at least WELL_IN_VIEW pixels at q."""
    return bool((link_pixel_counts(station, station_context, q) >= WELL_IN_VIEW).all())


# The object's placements (object_scene), checked with the arm's plant.
@functools.lru_cache(maxsize=16)
def _placement_problem(text: str) -> str:
    return _find_placement_problem(station_config_from_yaml(text))


def object_placement_problem(config: StationConfig) -> str:
    """'' when the object's configured placements are sound; otherwise what is wrong, with
    the YAML key to change: the box out of the camera's view somewhere in its region, or
    inside the arm (or the arm inside the table) at ``arm.initial_positions``. Off the table
    is ``ObjectConfig.validate``'s."""
    if config.object is None:
        return ""
    return _placement_problem(dump_yaml(config))


def _find_placement_problem(config: StationConfig) -> str:
    for X in object_scene.region_placements(config.object):
        if not object_scene.in_view(config, X):
            xy, yaw = X[:2, 3], np.arctan2(X[1, 0], X[0, 0])
            return (f"object.region_center / object.region_half_range / object.yaw_range put "
                    f"the box out of the camera's view (at x {xy[0]:.3f}, y {xy[1]:.3f} m, yaw "
                    f"{yaw:.2f} rad some corner leaves the image); move the region toward "
                    "camera.target or shrink it.")
    builder = DiagramBuilder()
    plant, scene_graph, _ = add_arm(builder, config)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    instance = arm_instance(plant)
    plant.SetPositions(plant_context, instance, np.asarray(config.arm.initial_positions, float))
    object_scene.set_object_pose(plant, plant_context, object_scene.rest_pose(
        config.object, config.object.region_center, 0.0))
    query = scene_graph.get_query_output_port().Eval(
        scene_graph.GetMyContextFromRoot(context))
    hits = object_scene.arm_contacts(plant, query, instance)
    if object_scene.OBJECT_NAME in hits:
        return ("object.region_center places the box inside the arm at arm.initial_positions; "
                "move it away from the arm.")
    if "table" in hits:
        return ("object.table.top_z puts the table through the arm at arm.initial_positions; "
                "lower the table or change arm.initial_positions.")
    return ""


def check_object_placement(config: StationConfig) -> None:
    problem = object_placement_problem(config)
    if problem:
        raise ValueError(problem)


STATION_CHECKS.append(check_object_placement)  # load_station_config names the file
