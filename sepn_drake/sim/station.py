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
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    MakeRenderEngineVtk,
    MeshcatVisualizer,
    RenderEngineVtkParams,
    Role,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import BodyIndex, PdControllerGains
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (
    Adder,
    Demultiplexer,
    Gain,
    MatrixGain,
    Multiplexer,
    Saturation,
    ZeroOrderHold,
)
from pydrake.systems.sensors import ImageLabel16I, RgbdSensor

from ..config import (
    NUM_JOINTS,
    RIGHT_ARM_JOINTS,
    STATION_CHECKS,
    StationConfig,
    dump_yaml,
    station_config_from_yaml,
)
from . import object_scene
from .baxter_model import PART_NAMES, baxter_urdf
from .camera import RENDERER, CameraGeometry, configured_camera_pose, drake_camera_config
from .ground_truth import NUM_PARTS, OBJECT_PART, part_ids_from_labels
from .noise import NoisyCommandChannel, NoisyDepthImage, jittered_camera_pose
from .resize import AreaResize
from .se3 import from_rigid_transform, inverse

MIN_LINK_PIXELS = 5  # a link counts as in view with at least this many pixels
# Camera jitter (in noise sigmas, each direction) under which a body left out of the renders
# (``render_hidden_bodies=False``) must still be hidden.
HIDDEN_JITTER_SIGMAS = 4.0


class _FiniteCommandCheck(LeafSystem):
    """Passes the velocity command through, refusing a NaN or infinite one with an error.

    Its output depends on its input only (not on time), so Drake caches it: the check runs
    once per new command value, not on every integrator tick.
    """

    def __init__(self, n: int):
        super().__init__()
        self._n = n
        self._command = self.DeclareVectorInputPort("velocity_command", n)
        self.DeclareVectorOutputPort(
            "velocity_command", n, self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._command.get_index())})

    def _calc(self, context, output):
        v = self._command.Eval(context)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"baxter.velocity_command holds a non-finite value {v.tolist()} "
                             f"at t = {context.get_time():.4f} s; it was not integrated. "
                             "Send finite joint velocities (rad/s).")
        output.SetFromVector(v)


class VelocityCommandIntegrator(Diagram):
    """Integrates joint-velocity commands into position commands clamped to joint limits.

    Every ``period`` (first at t = 0): q <- clip(q + period v, lower, upper) and the
    velocity actually applied v_a <- (q_new - q) / period (zero on a joint held at a
    limit). Outputs the position command q and the PD desired state [q, v_a]. A NaN or
    infinite command is refused with an error instead of being integrated.

    Built from Drake's C++ systems (a Python callback at 250 Hz would cost most of a
    station step): two ZeroOrderHolds (q and v_a, the discrete state, updated together from
    the pre-update values) around Gain, Adder and Saturation.
    """

    def __init__(self, lower, upper, period: float):
        super().__init__()
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        n = len(lower)
        self._n, self._lower, self._upper = n, lower, upper
        b = DiagramBuilder()
        check = b.AddNamedSystem("finite_check", _FiniteCommandCheck(n))
        step = b.AddNamedSystem("step", Gain(period, n))  # period * v
        add = b.AddNamedSystem("add", Adder(2, n))  # q + period * v
        clamp = b.AddNamedSystem("clamp", Saturation(lower, upper))
        self._q = b.AddNamedSystem("q", ZeroOrderHold(period, n))
        pair = b.AddNamedSystem("q_new_and_q", Multiplexer([n, n]))
        diff = b.AddNamedSystem("difference", MatrixGain(np.hstack([np.eye(n), -np.eye(n)])))
        rate = b.AddNamedSystem("rate", Gain(1.0 / period, n))  # (q_new - q) / period
        self._v = b.AddNamedSystem("v_applied", ZeroOrderHold(period, n))
        desired = b.AddNamedSystem("desired_state", Multiplexer([n, n]))
        b.Connect(check.get_output_port(), step.get_input_port())
        b.Connect(self._q.get_output_port(), add.get_input_port(0))
        b.Connect(step.get_output_port(), add.get_input_port(1))
        b.Connect(add.get_output_port(), clamp.get_input_port())
        b.Connect(clamp.get_output_port(), self._q.get_input_port())
        b.Connect(clamp.get_output_port(), pair.get_input_port(0))
        b.Connect(self._q.get_output_port(), pair.get_input_port(1))
        b.Connect(pair.get_output_port(), diff.get_input_port())
        b.Connect(diff.get_output_port(), rate.get_input_port())
        b.Connect(rate.get_output_port(), self._v.get_input_port())
        b.Connect(self._q.get_output_port(), desired.get_input_port(0))
        b.Connect(self._v.get_output_port(), desired.get_input_port(1))
        b.ExportInput(check.get_input_port(), "velocity_command")
        b.ExportOutput(self._q.get_output_port(), "position_commanded")
        b.ExportOutput(desired.get_output_port(), "desired_state")
        b.BuildInto(self)

    def set_positions(self, context, q) -> None:
        q = np.asarray(q, float)
        if q.shape != (self._n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"commanded positions must be {self._n} finite values, got {q}.")
        q = np.clip(q, self._lower, self._upper)
        self._q.SetVectorState(self.GetMutableSubsystemContext(self._q, context), q)
        self._v.SetVectorState(self.GetMutableSubsystemContext(self._v, context),
                               np.zeros(self._n))


class LabelToPartImage(LeafSystem):
    """Label image (body indices) -> part ids (0 background, 1..7 right-arm links)."""

    def __init__(self, intrinsics, label_to_part: np.ndarray):
        super().__init__()
        self._lookup = np.asarray(label_to_part, np.uint8)
        self._label = self.DeclareAbstractInputPort(
            "label_image", AbstractValue.Make(ImageLabel16I(intrinsics.width, intrinsics.height)))
        self.DeclareAbstractOutputPort(
            "part_image",
            lambda: AbstractValue.Make(np.zeros((intrinsics.height, intrinsics.width), np.uint8)),
            self._calc)

    def _calc(self, context, output):
        output.set_value(part_ids_from_labels(self._label.Eval(context).data[:, :, 0],
                                              self._lookup))


def jitter_camera(station, station_context, noise_config, rng) -> None:
    """Moves the camera by the noise model's per-trajectory pose jitter (in the Context)."""
    camera = station.GetSubsystemByName("camera")
    camera_context = station.GetMutableSubsystemContext(camera, station_context)
    X = jittered_camera_pose(camera.default_X_PB().GetAsMatrix4(), noise_config, rng)
    camera.SetX_PB(camera_context, RigidTransform(X))


class LinkPosesInCamera(LeafSystem):
    """Poses (n, 4, 4) of bodies (the right-arm links s0..w2) in the camera frame; with
    ``single`` one body's pose (4, 4) (the object's)."""

    def __init__(self, link_body_indices, output_name: str = "link_poses_in_camera",
                 single: bool = False):
        super().__init__()
        self._indices = [int(i) for i in link_body_indices]
        self._single = single
        self._body_poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self._camera_pose = self.DeclareAbstractInputPort(
            "camera_pose", AbstractValue.Make(RigidTransform()))
        shape = (4, 4) if single else (len(self._indices), 4, 4)
        self.DeclareAbstractOutputPort(
            output_name, lambda: AbstractValue.Make(np.zeros(shape)), self._calc)

    def _calc(self, context, output):
        poses = self._body_poses.Eval(context)
        X_CW = inverse(from_rigid_transform(self._camera_pose.Eval(context)))
        value = np.stack([X_CW @ poses[i].GetAsMatrix4() for i in self._indices])
        output.set_value(value[0] if self._single else value)


def arm_link_bodies(plant, instance):
    """The child bodies of the seven right-arm joints, in order s0..w2."""
    return [plant.GetJointByName(j, instance).child_body() for j in RIGHT_ARM_JOINTS]


def label_to_part_lookup(plant) -> np.ndarray:
    """Lookup table: render label (body index) -> part id.

    A body belongs to the part of the nearest right-arm joint above it in the kinematic
    tree, so the hand, gripper and fingers (welded to the wrist) all map to w2.
    """
    arm_joint_to_part = {}
    parent_joint = {}
    for joint_index in plant.GetJointIndices():
        joint = plant.get_joint(joint_index)
        parent_joint[int(joint.child_body().index())] = joint
        if joint.name() in RIGHT_ARM_JOINTS:
            arm_joint_to_part[int(joint.index())] = RIGHT_ARM_JOINTS.index(joint.name()) + 1
    lookup = np.zeros(plant.num_bodies(), np.uint8)
    for b in range(plant.num_bodies()):
        body = b
        while body in parent_joint:
            joint = parent_joint[body]
            if int(joint.index()) in arm_joint_to_part:
                lookup[b] = arm_joint_to_part[int(joint.index())]
                break
            body = int(joint.parent_body().index())
    if object_scene.has_object(plant):
        lookup[int(object_scene.object_body(plant).index())] = OBJECT_PART
    return lookup


def num_moving_parts(plant) -> int:
    """The part ids above the background: 7 links, 8 with the object."""
    return NUM_PARTS + (1 if object_scene.has_object(plant) else 0)


def _add_room(plant, config: StationConfig) -> None:
    room = config.room
    if not room.include:
        return
    world = plant.world_body()
    grey = np.array([0.6, 0.6, 0.6, 1.0])
    plant.RegisterVisualGeometry(world, RigidTransform([0.5, 0.0, room.floor_z - 0.05]),
                                 Box(12.0, 12.0, 0.1), "floor", grey)
    plant.RegisterVisualGeometry(world, RigidTransform([0.5, room.back_wall_y + 0.05, 1.0]),
                                 Box(12.0, 0.1, 8.0), "back_wall", np.array([0.7, 0.7, 0.65, 1.0]))


def _camera(config: StationConfig, geometry: CameraGeometry, scene_graph) -> RgbdSensor:
    c = config.camera
    color_camera, depth_camera = drake_camera_config(c, geometry.sensor).MakeCameras()
    X_WC = RigidTransform(configured_camera_pose(c))
    return RgbdSensor(parent_id=scene_graph.world_frame_id(), X_PB=X_WC,
                      color_camera=color_camera, depth_camera=depth_camera)


def _add_arm(builder, config: StationConfig):
    """The plant with Baxter (only the right arm moves, PD-actuated, gravity compensated)
    and the room; returns (plant, scene_graph, arm instance)."""
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=config.arm.time_step,
                             discrete_contact_approximation="sap",
                             **({"contact_model": "hydroelastic_with_fallback"}
                                if config.object is not None else {})), builder)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    (instance,) = Parser(plant).AddModels(str(baxter_urdf(config.model)))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", instance))
    # Perfect gravity compensation: the PD actuators only track the command.
    plant.set_gravity_enabled(instance, False)
    for j, name in enumerate(RIGHT_ARM_JOINTS):
        joint = plant.GetJointByName(name, instance)
        actuator = plant.AddJointActuator(f"{name}_actuator", joint,
                                          effort_limit=float("inf"))
        actuator.set_controller_gains(PdControllerGains(p=config.arm.kp[j],
                                                        d=config.arm.kd[j]))
    _add_room(plant, config)
    if config.object is not None:
        object_scene.add_to_plant(plant, scene_graph, config.object, _arm_part_bodies(plant),
                                  config.room.floor_z if config.room.include else None)
    plant.Finalize()
    if config.object is not None:
        object_scene.filter_arm_collisions(plant, scene_graph, instance)
    return plant, scene_graph, instance


def _arm_part_bodies(plant):
    """The bodies that move with the right arm (part id > 0), before any object exists."""
    part_of = label_to_part_lookup(plant)
    return [plant.get_body(BodyIndex(b)) for b in range(plant.num_bodies()) if part_of[b] > 0]


def _add_command_path(builder, config: StationConfig, plant, instance, noise_seed: int):
    """Velocity command (through the noisy channel when noise is on) -> integrator -> PD
    desired state; exports the command input and the position command."""
    integrator = builder.AddNamedSystem(
        "velocity_integrator",
        VelocityCommandIntegrator(*arm_limits(plant, instance), config.arm.command_period))
    builder.Connect(integrator.GetOutputPort("desired_state"),
                    plant.get_desired_state_input_port(instance))
    command_input = integrator.get_input_port()
    if config.noise.enabled:
        channel = builder.AddNamedSystem("command_channel", NoisyCommandChannel(
            config.noise, config.camera.fps, noise_seed, NUM_JOINTS))
        builder.Connect(channel.get_output_port(), command_input)
        command_input = channel.get_input_port()
    builder.ExportInput(command_input, "baxter.velocity_command")
    builder.ExportOutput(integrator.GetOutputPort("position_commanded"),
                         "baxter.position_commanded")
    demux = builder.AddNamedSystem("state_demux", Demultiplexer([NUM_JOINTS, NUM_JOINTS]))
    builder.Connect(plant.get_state_output_port(instance), demux.get_input_port())
    builder.ExportOutput(demux.get_output_port(0), "baxter.position_measured")
    builder.ExportOutput(demux.get_output_port(1), "baxter.velocity_measured")


def _add_camera_path(builder, config: StationConfig, plant, scene_graph, instance,
                     noise_seed: int) -> None:
    """The depth camera at the sensor's resolution (with depth noise when noise is on), its
    part image, the area resize to the model's images, and the links' poses in the camera
    frame."""
    scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL")))
    geometry = CameraGeometry.from_config(config.camera)
    sensor = builder.AddNamedSystem("camera", _camera(config, geometry, scene_graph))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    K_sensor = geometry.sensor
    depth_port = sensor.depth_image_32F_output_port()
    if config.noise.enabled:
        noisy_depth = builder.AddNamedSystem(
            "depth_noise", NoisyDepthImage(K_sensor, config.noise, config.camera.fps,
                                           noise_seed))
        builder.Connect(depth_port, noisy_depth.get_input_port())
        depth_port = noisy_depth.get_output_port()
    builder.ExportOutput(depth_port, "sensor.depth_image")
    builder.ExportOutput(sensor.label_image_output_port(), "sensor.label_image")
    builder.ExportOutput(sensor.body_pose_in_world_output_port(), "camera.pose")

    to_parts = builder.AddNamedSystem("sensor_part_image",
                                      LabelToPartImage(K_sensor, label_to_part_lookup(plant)))
    builder.Connect(sensor.label_image_output_port(), to_parts.get_input_port())
    builder.ExportOutput(to_parts.get_output_port(), "sensor.part_image")

    resize = builder.AddNamedSystem("resize", AreaResize(geometry, num_moving_parts(plant)))
    builder.Connect(depth_port, resize.GetInputPort("depth_image"))
    builder.Connect(to_parts.get_output_port(), resize.GetInputPort("part_image"))
    for name in ("depth_image", "point_cloud_image", "part_image", "part_share",
                 "part_moments"):
        builder.ExportOutput(resize.GetOutputPort(name), f"camera.{name}")

    link_poses = builder.AddNamedSystem(
        "link_poses", LinkPosesInCamera([b.index() for b in arm_link_bodies(plant, instance)]))
    builder.Connect(plant.get_body_poses_output_port(), link_poses.GetInputPort("body_poses"))
    builder.Connect(sensor.body_pose_in_world_output_port(),
                    link_poses.GetInputPort("camera_pose"))
    builder.ExportOutput(link_poses.get_output_port(), "baxter.link_poses_in_camera")
    if object_scene.has_object(plant):
        object_pose = builder.AddNamedSystem("object_pose", LinkPosesInCamera(
            [object_scene.object_body(plant).index()], "pose_in_camera", single=True))
        builder.Connect(plant.get_body_poses_output_port(),
                        object_pose.GetInputPort("body_poses"))
        builder.Connect(sensor.body_pose_in_world_output_port(),
                        object_pose.GetInputPort("camera_pose"))
        builder.ExportOutput(object_pose.get_output_port(), "object.pose_in_camera")


def _visual_geometries(plant, body_index: int):
    return plant.GetVisualGeometriesForBody(plant.get_body(BodyIndex(body_index)))


def _jittered_camera_poses(X_WC: np.ndarray, noise_config) -> list[np.ndarray]:
    """X_WC and X_WC moved by ``HIDDEN_JITTER_SIGMAS`` of the noise model's camera jitter
    along and about each axis, one at a time (as ``noise.jittered_camera_pose`` moves it:
    translation in the world, rotation about the camera)."""
    dp = HIDDEN_JITTER_SIGMAS * noise_config.camera_position_sigma
    da = HIDDEN_JITTER_SIGMAS * noise_config.camera_rotation_sigma
    poses = [np.array(X_WC, float)]
    for axis in np.eye(3):
        for sign in (-1.0, 1.0):
            moved = np.array(X_WC, float)
            moved[:3, 3] += sign * dp * axis
            turned = np.array(X_WC, float)
            turned[:3, :3] = turned[:3, :3] @ RotationMatrix(AngleAxis(sign * da, axis)).matrix()
            poses += [moved, turned]
    return poses


# hidden_fixed_bodies' answers in this process, by the settings they depend on: a sweep
# builds a station per task, and the answer costs 13 label renders.
_HIDDEN_BODIES: dict[tuple, list[int]] = {}


def hidden_fixed_bodies(station, config: StationConfig) -> list[int]:
    """Indices of the bodies that never show in the camera's images: fixed ones (not the
    right arm's) that the other fixed geometry hides, or that lie outside the view, from
    the camera's pose and from every pose in ``_jittered_camera_poses``. The right arm only
    ever hides more, so a render without them is the same, pixel for pixel: Baxter's
    tucked left forearm, wrist and gripper behind the torso, the sonar ring, the head's
    collision shells."""
    key = tuple(dump_yaml(part) for part in (config.model, config.camera, config.room)) + (
        config.noise.camera_position_sigma, config.noise.camera_rotation_sigma) + (
        (dump_yaml(config.object),) if config.object is not None else ())
    if key not in _HIDDEN_BODIES:
        _HIDDEN_BODIES[key] = _find_hidden_fixed_bodies(station, config)
    return list(_HIDDEN_BODIES[key])


def _find_hidden_fixed_bodies(station, config: StationConfig) -> list[int]:
    plant = station_plant(station)
    scene_graph = station.GetSubsystemByName("scene_graph")
    camera = station.GetSubsystemByName("camera")
    context = station.CreateDefaultContext()
    scene_graph_context = scene_graph.GetMyMutableContextFromRoot(context)
    part_of = label_to_part_lookup(plant)
    rendered = [b for b in range(plant.num_bodies()) if _visual_geometries(plant, b)]
    for b in rendered:  # the scene without the arm: what hides a body does not move
        if part_of[b] > 0:
            for g in _visual_geometries(plant, b):
                scene_graph.RemoveRole(scene_graph_context, plant.get_source_id(), g,
                                       Role.kPerception)
    camera_context = camera.GetMyMutableContextFromRoot(context)
    seen = set()
    for X in _jittered_camera_poses(camera.default_X_PB().GetAsMatrix4(), config.noise):
        camera.SetX_PB(camera_context, RigidTransform(X))
        labels = station.GetOutputPort("sensor.label_image").Eval(context).data
        seen |= set(np.unique(labels).tolist())  # render label = body index
    world = int(plant.world_body().index())
    return [b for b in rendered if part_of[b] == 0 and b != world and b not in seen]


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
    plant, scene_graph, instance = _add_arm(builder, config)
    _add_command_path(builder, config, plant, instance, noise_seed)
    _add_camera_path(builder, config, plant, scene_graph, instance, noise_seed)
    builder.ExportOutput(plant.get_body_poses_output_port(), "plant.body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name("baxter_station")
    plant.SetDefaultPositions(instance, np.asarray(config.arm.initial_positions, float))
    if not render_hidden_bodies:
        # Off the model, before any caller makes a Context: every Context has them out.
        for b in hidden_fixed_bodies(diagram, config):
            for g in _visual_geometries(plant, b):
                scene_graph.RemoveRole(plant.get_source_id(), g, Role.kPerception)
    return diagram


def arm_kinematics(config: StationConfig):
    """A diagram holding the arm's plant alone (the config's object left out): the
    kinematics that motion planning (IK) needs in an object scene, whose plant also holds
    the box's free body. Keep the diagram; its ``plant`` subsystem is the plant."""
    builder = DiagramBuilder()
    _add_arm(builder, dataclasses.replace(config, object=None))
    return builder.Build()


def station_plant(station):
    return station.GetSubsystemByName("plant")


def camera_geometry(station) -> CameraGeometry:
    """The sensor's and the model image's intrinsics the station was built with (made
    once, in ``make_station``, and held by its resize)."""
    return station.GetSubsystemByName("resize").geometry


def arm_instance(plant):
    return plant.GetJointByName(RIGHT_ARM_JOINTS[0]).model_instance()


def joint_limits(station) -> tuple[np.ndarray, np.ndarray]:
    plant = station_plant(station)
    return arm_limits(plant, arm_instance(plant))


def arm_limits(plant, instance) -> tuple[np.ndarray, np.ndarray]:
    """The right arm's joint-position limits (the plant's, less any object's free body)."""
    return (plant.GetPositionsFromArray(instance, plant.GetPositionLowerLimits()),
            plant.GetPositionsFromArray(instance, plant.GetPositionUpperLimits()))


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


def command_in_frame(station, station_context, frame: int) -> np.ndarray:
    """The velocity command that reaches the arm during camera frame ``frame``, read at
    the frame's start with the frame's command on ``baxter.velocity_command``: that
    command itself on a clean station, late and noisy through the noisy one."""
    if station.HasSubsystemNamed("command_channel"):
        channel = station.GetSubsystemByName("command_channel")
        return channel.command_in_frame(station.GetSubsystemContext(channel, station_context),
                                        frame)
    return station.GetInputPort("baxter.velocity_command").Eval(station_context)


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
    plant, scene_graph, _ = _add_arm(builder, config)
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
