"""Closed-loop servo runs: the station, a pose source and a controller composed in one
Diagram, one task.

The servo diagram, by model:
- an SE3-Pose-Net: station ``camera.point_cloud_image`` (and ``baxter.position_measured``
  for +JA) -> ``PoseEncoder`` -> ``PoseController`` (``LearnedTransition``);
- the oracle: station ``baxter.link_poses_in_camera`` -> ``TruePoses`` ->
  ``PoseController`` (``KinematicTransition``);
- an SE3-Net or flow net: the station's point cloud, part image and link poses ->
  ``PointSpaceController``;

and the controller's ``joint_velocities`` -> station ``baxter.velocity_command`` (the
velocity integrator). Method "mpc" puts a ``PoseMPC`` (the planner, same ports) where the
``PoseController`` is. A run's record counts the steps at which a true link origin was
inside a keep-out box (the config's and the task's): a run with one fails. The goal input
is exported (``servo.goal_poses`` or ``servo.goal_link_poses``) and fixed in the Context:
``run_task`` evaluates the pose source (or the station's link poses) once with the arm at
the goal.
"""

import dataclasses
import time
import zlib
from pathlib import Path

import numpy as np
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from ..config import NUM_JOINTS
from ..control.controller import PointSpaceController, PoseController, PoseMPC
from ..control.encoder import PoseEncoder, TruePoses
from ..control.runtimes import calibration_points, compute_threads
from ..control.servo_config import ServoConfig, apply_overrides
from ..control.servo_models import (
    GoalRelativeGoal,
    JitteredPoses,
    KinematicTransition,
    LearnedPoses,
    LearnedTransition,
    PointSpaceModel,
)
from ..control.steps import error_of
from ..learning.checkpoints import (
    CheckpointError,
    CheckpointMismatch,
    check_checkpoint,
    load_checkpoint,
    model_from_checkpoint,
)
from ..learning.goal_relative import load_goal_relative
from ..sim.camera import CameraGeometry
from ..sim.station import jitter_camera, joint_limits, make_station, set_arm_positions
from ..task_set import ServoTask
from .servo_record import (  # noqa: F401 (failure_class, success_original: the record's API)
    BLIND_PROBE_DEG,
    failure_class,
    run_record,
    success_original,
)
from .tasks import check_task


@dataclasses.dataclass
class ServoModel:
    """A servo's model, read once: the oracle (no net), or a checkpoint's net and metadata."""

    name: str
    net: torch.nn.Module | None = None
    checkpoint: dict | None = None

    @property
    def joint_angles(self) -> bool:
        """Whether it sees the joint angles (what the checkpoint says, not its file name)."""
        return self.net is None or self.net.config.joint_angles

    def horizon(self, period: float) -> float:
        """Servo periods between the frames of an SE3-Pose-Net's training pairs: how far
        ahead its transition predicts."""
        return self.checkpoint["data"]["dt"] / period

    @property
    def reads(self) -> str:
        if self.net is None:
            return "true link poses (joint angles + kinematics)"
        seen = "depth+joint_angles" if self.joint_angles else "depth"
        return seen if self.net.config.family == "sepn" else seen + " (+ true data association)"


def load_servo_model(model_name: str, station_config) -> ServoModel:
    """'oracle', or a checkpoint file, read once; a checkpoint trained for another
    resolution or camera, or without its frames' spacing, is refused."""
    if model_name == "oracle":
        return ServoModel("oracle")
    path = Path(model_name)
    if not path.is_file():
        raise FileNotFoundError(f"servo model {model_name!r} is neither 'oracle' nor an "
                                "existing checkpoint file (.pt).")
    checkpoint = load_checkpoint(path)
    c = station_config.camera
    check_checkpoint(checkpoint, (c.height, c.width), CameraGeometry.from_config(c).model,
                     where=str(path))
    net = model_from_checkpoint(checkpoint, path)
    if net.config.family == "sepn" and not checkpoint.get("data", {}).get("dt"):
        raise CheckpointError(f"checkpoint {path} does not say how far apart its training "
                              "frames were (data.dt): retrain it with scripts/train.py.")
    return ServoModel(model_name, net, checkpoint)


def servo_config_for(model: ServoModel, method: str,
                     overrides: dict | None = None) -> ServoConfig:
    """Top six joints for models without joint angles, all seven with (and the oracle).
    A depth-only SE3-Pose-Net servos with the model monitor off (``monitor.window`` 0): on
    the development sets the monitor stopped runs that went on to converge without it
    (issue 27, ``studies/wrist/README.md``); ``monitor.window`` in ``overrides`` turns it back on.
    ``overrides``: settings by dotted key (``{"stop.max_steps": 8}``, ``servo_config``)."""
    joints = list(range(7)) if model.joint_angles else list(range(6))
    config = ServoConfig(method=method, controlled_joints=joints)
    if model.net is not None and model.net.config.family == "sepn" and not model.joint_angles:
        config.monitor.window = 0
        config.own_moves.enabled = True
    return apply_overrides(config, overrides)


def settle_precision(station_config, model_name: str, method: str,
                     overrides: dict | None = None) -> None:
    """Makes a learned model's servo precision choice once, here (``precision: auto``
    times fp32 and bf16 where the rules leave it open, into the per-CPU cache), so that a
    sweep's worker processes all read that one cached answer instead of each timing on a
    machine the others load."""
    model = load_servo_model(model_name, station_config)
    if model.net is None:
        return
    runtime = servo_config_for(model, method, overrides).runtime
    if runtime.precision != "auto" or runtime.name == "openvino_int8":  # int8: fp32 by rule
        return
    if model.net.config.family == "sepn":
        LearnedPoses(model.net, runtime.precision, runtime.name, threads=runtime.threads)
    else:
        PointSpaceModel(model.net, runtime.precision, runtime.threads)


def _check_camera_placement(model: ServoModel, station) -> None:
    trained_pose = model.checkpoint.get("data", {}).get("camera_pose")
    if trained_pose is None:
        return
    here = station.GetSubsystemByName("camera").default_X_PB().GetAsMatrix4()
    offset = np.linalg.norm(np.asarray(trained_pose)[:3, 3] - here[:3, 3])
    if offset > 0.05:
        raise CheckpointMismatch(
            f"checkpoint {model.name} was trained with the camera {offset:.3f} m from where "
            "this station's camera is; use the config it was trained with.")


@dataclasses.dataclass
class ServoLoop:
    """The servo diagram and the parts a run reaches into."""

    diagram: object
    station: object
    controller: object
    goal_source: object  # the output port whose value at the goal is the goal
    goal_input: object  # the diagram's exported goal input
    joint_log: object  # VectorLogSink: the joint positions each controller step read
    # The learned net's precision: what was chosen and why (PrecisionChoice.record()).
    precision: dict | None = None
    # The output the controller compares with its goal_poses (the pose source's poses);
    # None for the point-space controllers.
    pose_output: object = None


def _pose_source(builder, station, model: ServoModel, config: ServoConfig):
    """The oracle's TruePoses or an SE3-Pose-Net's PoseEncoder, wired to the station, and
    the transition that goes with it, and the net's precision choice (None: the oracle)."""
    out = station.GetOutputPort
    dt = 1.0 / config.rate_hz
    if model.net is None and config.goal_relative.checkpoint:
        raise CheckpointMismatch("goal_relative.checkpoint serves a depth-only SE3-Pose-Net; "
                                 "the oracle reads the true poses: servo it without one.")
    if model.net is None and config.own_moves.enabled:
        raise CheckpointMismatch("own_moves reads the model image; the oracle reads the true "
                                 "poses: servo it with own_moves.enabled=false.")
    if model.net is None:
        source = builder.AddNamedSystem("true_poses", TruePoses())
        builder.Connect(out("baxter.link_poses_in_camera"), source.get_input_port())
        return source, KinematicTransition(station.GetSubsystemByName("plant"), dt), None
    calibration = None  # read only for the runtime that needs it
    runtime = config.runtime
    if runtime.name == "openvino_int8":
        calibration = calibration_points(runtime.calibration_data)
    poses = LearnedPoses(model.net, runtime.precision, runtime.name, calibration,
                         threads=runtime.threads)
    if config.pose_jitter > 0:
        poses = JitteredPoses(poses, config.pose_jitter, config.pose_jitter_seed)
    goal_relative = None
    if config.goal_relative.checkpoint:
        goal_relative = _goal_relative(model, poses, config)
    source = builder.AddNamedSystem("encoder", PoseEncoder(
        poses, goal_relative, goal_image=config.own_moves.enabled))
    builder.Connect(out("camera.point_cloud_image"), source.GetInputPort("point_cloud"))
    if model.joint_angles:
        builder.Connect(out("baxter.position_measured"), source.GetInputPort("joint_angles"))
    return source, LearnedTransition(model.net, model.horizon(dt)), poses.choice


def _goal_relative(model: ServoModel, poses, config: ServoConfig) -> GoalRelativeGoal:
    """The goal-relative estimator of ``config.goal_relative``, checked against the model it
    serves before anything runs: a depth-only SE3-Pose-Net (background + the 7 links'
    poses) servoing six joints (it holds w2; a +JA net's goal poses would need the goal's
    joint angles), and the estimator made for its image size."""
    path = config.goal_relative.checkpoint
    estimator, _ = load_goal_relative(path)
    problem = ""
    if model.joint_angles or sorted(config.controlled_joints) != list(range(6)):
        problem = ("serves a depth-only SE3-Pose-Net that servos s0..w1 (a +JA net, the "
                   "oracle or a seven-joint servo cannot use it)")
    elif poses.num_poses != NUM_JOINTS + 1:
        problem = (f"moves the {NUM_JOINTS} links' poses after the background's; {model.name} "
                   f"has {poses.num_poses} pose channels")
    elif (estimator.config.height, estimator.config.width) != tuple(poses.image_shape):
        problem = (f"was trained at {estimator.config.height}x{estimator.config.width}, "
                   f"{model.name} reads {poses.image_shape[0]}x{poses.image_shape[1]}")
    if problem:
        raise CheckpointMismatch(f"goal_relative.checkpoint {path} {problem}; servo without it "
                                 "(goal_relative.checkpoint='').")
    return GoalRelativeGoal(estimator, config.goal_relative.near_deg,
                            config.goal_relative.far_deg, config.goal_relative.links)


def _controller(builder, station, model: ServoModel, config: ServoConfig):
    """The model's controller (and pose source) wired to the station; returns it, its goal
    inputs (the first exported, the others fed from it), the output port whose value at
    the goal is the goal (the goal image's point cloud where the goal-relative estimator or
    the finisher reads it), the poses the controller reads, and the net's precision choice
    (None: the oracle)."""
    out = station.GetOutputPort
    if model.net is None or model.net.config.family == "sepn":
        source, transition, choice = _pose_source(builder, station, model, config)
        system = PoseMPC if config.method == "mpc" else PoseController
        image_shape = out("camera.point_cloud_image").Allocate().get_value().shape[1:]
        controller = builder.AddNamedSystem(
            "controller", system(transition, config, image_shape=image_shape,
                                 kinematics=KinematicTransition(
                                     station.GetSubsystemByName("plant"),
                                     1.0 / config.rate_hz)))
        poses = source.GetOutputPort("poses")
        builder.Connect(poses, controller.GetInputPort("poses"))
        if not source.HasInputPort("goal_point_cloud"):
            return controller, [controller.GetInputPort("goal_poses")], poses, poses, choice
        # The goal is an image: the encoder's goal path (the estimator's, or the goal
        # image's own poses) gives the goal poses, and the finisher reads the image too.
        builder.Connect(source.GetOutputPort("goal_poses"), controller.GetInputPort("goal_poses"))
        goals = [source.GetInputPort("goal_point_cloud")]
        if controller.HasInputPort("goal_point_cloud"):
            builder.Connect(out("camera.point_cloud_image"), controller.GetInputPort("point_cloud"))
            goals.append(controller.GetInputPort("goal_point_cloud"))
        return controller, goals, out("camera.point_cloud_image"), poses, choice
    if config.goal_relative.checkpoint:
        raise CheckpointMismatch(f"goal_relative.checkpoint serves a depth-only SE3-Pose-Net; "
                                 f"{model.name} is a point-space {model.net.config.family} "
                                 "model: servo it without one.")
    if config.method == "mpc":
        raise ValueError(f"servo method 'mpc' plans over an SE3-Pose-Net's transition or the "
                         f"oracle's; {model.name} is a point-space "
                         f"{model.net.config.family} model: use --methods gn or backprop.")
    point_model = PointSpaceModel(model.net, config.runtime.precision, config.runtime.threads)
    controller = builder.AddNamedSystem("controller", PointSpaceController(point_model, config))
    for port, name in (("camera.point_cloud_image", "point_cloud"),
                       ("camera.part_image", "part_image"),
                       ("baxter.link_poses_in_camera", "link_poses")):
        builder.Connect(out(port), controller.GetInputPort(name))
    if model.joint_angles:
        builder.Connect(out("baxter.position_measured"), controller.GetInputPort("joint_angles"))
    if config.own_moves.enabled:
        raise ValueError(f"servo own_moves serves an SE3-Pose-Net's pose servo; {model.name} is "
                         f"a point-space {model.net.config.family} model: servo it with "
                         "own_moves.enabled=false.")
    return (controller, [controller.GetInputPort("goal_link_poses")],
            out("baxter.link_poses_in_camera"), None, point_model.choice)


def make_servo_station(station_config, meshcat=None, noise_seed: int = 0):
    """The station as a servo builds it. The servo reads the point cloud alone, so the
    bodies the camera never sees stay out of the renders (the same images to float
    rounding, a cheaper render; sim.station.hidden_fixed_bodies)."""
    return make_station(station_config, meshcat=meshcat, noise_seed=noise_seed,
                        render_hidden_bodies=False)


def build_servo_diagram(station_config, model: ServoModel, servo_config: ServoConfig,
                        meshcat=None, noise_seed: int = 0) -> ServoLoop:
    """Station (noisy when ``station_config.noise.enabled``) + the model's pose source and
    controller, in one Diagram (see the module docstring)."""
    servo_config.validate()  # before any data is read for it
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_servo_station(
        station_config, meshcat=meshcat, noise_seed=noise_seed))
    if model.checkpoint is not None:
        _check_camera_placement(model, station)
    controller, goals, goal_source, pose_output, choice = _controller(builder, station, model,
                                                                      servo_config)
    builder.Connect(controller.GetOutputPort("joint_velocities"),
                    station.GetInputPort("baxter.velocity_command"))
    goal = goals[0]
    builder.ExportInput(goal, f"servo.{goal.get_name()}")
    for other in goals[1:]:  # one goal input, read by each system that needs it
        builder.ConnectInput(f"servo.{goal.get_name()}", other)
    for name in ("error", "done", "failed"):
        builder.ExportOutput(controller.GetOutputPort(name), f"servo.{name}")
    # Published at the controller's update times, before the updates: what each step read.
    joint_log = LogVectorOutput(station.GetOutputPort("baxter.position_measured"), builder,
                                publish_period=1.0 / servo_config.rate_hz)
    joint_log.set_name("joint_log")
    diagram = builder.Build()
    diagram.set_name("servo_loop")
    return ServoLoop(diagram, station, controller, goal_source,
                     diagram.GetInputPort(f"servo.{goal.get_name()}"), joint_log,
                     None if choice is None else choice.record(), pose_output)


def observe(station, station_context) -> dict:
    """Everything a servo model may read, from the station as it is now (renders)."""
    return {
        "point_cloud": station.GetOutputPort("camera.point_cloud_image")
        .Eval(station_context).copy(),
        "part_image": station.GetOutputPort("camera.part_image").Eval(station_context).copy(),
        "link_poses": station.GetOutputPort("baxter.link_poses_in_camera")
        .Eval(station_context).copy(),
        "joint_angles": station.GetOutputPort("baxter.position_measured")
        .Eval(station_context).copy(),
    }


class ServoRun:
    """A servo loop simulated one controller period at a time. Its record grows by
    appending (errors, model-monitor records) and in the joint log, never by copying."""

    def __init__(self, loop: ServoLoop, simulator: Simulator, period: float):
        self.loop, self.simulator, self.period = loop, simulator, period
        self._controller_context = loop.controller.GetMyContextFromRoot(
            simulator.get_context())
        self.steps = 0
        self.errors: list[float] = []
        self.compute_ms: list[float] = []
        self.commands: list[np.ndarray] = []  # the joint velocities each step commanded
        self.surprise: list[tuple] = []

    @property
    def state(self):
        return self.loop.controller.state(self._controller_context)

    def advance(self) -> None:
        """Simulates to just before the next controller step and records this one."""
        self.simulator.AdvanceTo((self.steps + 1) * self.period - 1e-9)
        self.steps += 1
        state = self.state
        if state.iterations > len(self.errors):
            self.errors.append(state.error)
            if not state.done:  # a step that computed a command
                self.compute_ms.append(state.compute_ms)
                self.commands.append(state.command)
        elif state.own_moves is not None and not state.done:  # the finisher's move
            self.commands.append(state.command)
        if state.surprise_count > len(self.surprise):
            self.surprise.append(state.surprise)

    def joint_positions(self) -> np.ndarray:
        """(steps, 7): the joint positions each controller step read."""
        return self.loop.joint_log.FindLog(self.simulator.get_context()).data().T


def goal_configuration(task: ServoTask, config: ServoConfig) -> np.ndarray:
    """The goal, with the joints the servo does not control held at their start values
    (a six-joint servo cannot turn w2, so a goal image with another w2 is unreachable and
    would pull the other joints, w0 above all, away from their goals to compensate)."""
    target_q = np.asarray(task.goal, float).copy()
    held = [j for j in range(len(target_q)) if j not in set(config.controlled_joints)]
    target_q[held] = np.asarray(task.start, float)[held]
    return target_q


# The goal scene's frame is numbered this: its sensor noise is drawn apart from the run's
# own frames (noise.NoisyDepthImage draws by frame number).
GOAL_FRAME_OFFSET = 1_000_000


def _fix_goal(loop: ServoLoop, context, target_q: np.ndarray, start,
              fps: float = 30.0) -> None:
    """The goal: what the goal source gives with the arm at ``target_q`` (one frame of the
    goal scene, its own sensor noise), computed once and fixed on the goal input; the arm
    is then put at ``start`` at time 0."""
    station_context = loop.station.GetMyMutableContextFromRoot(context)
    source_context = loop.goal_source.get_system().GetMyContextFromRoot(context)
    set_arm_positions(loop.station, station_context, target_q)
    context.SetTime(GOAL_FRAME_OFFSET / fps)
    goal = np.array(loop.goal_source.Eval(source_context), copy=True)
    context.SetTime(0.0)
    set_arm_positions(loop.station, station_context, start)
    loop.goal_input.FixValue(context, goal)


def step_budget(config: ServoConfig) -> int:
    """The most controller periods a run may take: the pose step's, and the finisher's
    (own_moves.max_steps) where it is on."""
    return config.stop.max_steps + 1 + (config.own_moves.max_steps if config.own_moves.enabled
                                        else 0)


def run_task(station_config, model_name: str, method: str, task: ServoTask,
             servo_overrides: dict | None = None, meshcat=None, progress=None,
             on_built=None) -> dict:
    """Servos ``task`` to completion and returns its record (joint errors per iteration).

    ``progress(run)``, if given, is called with the ``ServoRun`` after every controller
    step; ``on_built(diagram)`` with the loop's Diagram before it runs (to draw it, say)."""
    model = load_servo_model(model_name, station_config)
    config = servo_config_for(model, method, servo_overrides)
    # A task's keep-out boxes join the config's: the planner avoids them, every run counts them.
    config.keepout_boxes = [*config.keepout_boxes, *task.keepout]
    seed = zlib.crc32(task.name.encode())  # each task its own, repeatable, sensor noise
    loop = build_servo_diagram(station_config, model, config, meshcat, noise_seed=seed)
    check_task(loop.station, task)
    if on_built is not None:
        on_built(loop.diagram)
    simulator = Simulator(loop.diagram)
    context = simulator.get_mutable_context()
    if station_config.noise.enabled:
        jitter_camera(loop.station, loop.station.GetMyMutableContextFromRoot(context),
                      station_config.noise, np.random.default_rng(seed))
    target_q = goal_configuration(task, config)
    # The goal's encoding too runs on the servo's threads: its sums follow the thread count.
    with compute_threads(config.runtime.threads):
        _fix_goal(loop, context, target_q, task.start, station_config.camera.fps)
        run = ServoRun(loop, simulator, 1.0 / config.rate_hz)
        start = time.perf_counter()
        if meshcat is not None:
            meshcat.StartRecording(frames_per_second=30.0)
        while not run.state.done and run.steps <= step_budget(config):
            run.advance()
            if progress is not None:
                progress(run)
        wall = time.perf_counter() - start
        probe = _probe_pose_errors(loop, context, target_q, config)
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    record = run_record(run, model, method, task, config, target_q,
                     bool(station_config.noise.enabled), wall)
    record.update(probe)
    record["failure"] = failure_class(record)
    record["success_original"] = success_original(record["final_joint_error_deg"])
    return record


def _probe_pose_errors(loop: ServoLoop, context, target_q, config: ServoConfig) -> dict:
    """The pose source's error to the goal (the controller's measure, ``error_of`` over
    every channel) where the run stopped, and with the arm BLIND_PROBE_DEG from the goal in
    every controlled joint (the mean over +/-): a run that stopped on a far configuration
    the encoder rates as close as that is blind there. Point-space controllers compare
    points, not poses: NaN for them."""
    if not isinstance(loop.controller, PoseController):
        return {"pose_error_stop": float("nan"), "pose_error_probe": float("nan")}
    station = loop.station
    goal_port = loop.controller.GetInputPort("goal_poses")

    def pose_error(root_context):
        # The controller's own measure: its poses against the goal it steers to (which
        # the goal-relative estimator forms from the current image too).
        poses = loop.pose_output.Eval(
            loop.pose_output.get_system().GetMyContextFromRoot(root_context))
        goal = goal_port.Eval(loop.controller.GetMyContextFromRoot(root_context))
        return error_of(np.asarray(poses) - np.asarray(goal), config.error_scale)

    stop = pose_error(context)
    probe_context = context.Clone()
    station_context = station.GetMyMutableContextFromRoot(probe_context)
    errors = []
    for sign in (1.0, -1.0):
        q = np.asarray(target_q, float).copy()
        q[config.controlled_joints] += sign * np.radians(BLIND_PROBE_DEG)
        set_arm_positions(station, station_context, np.clip(q, *joint_limits(station)))
        errors.append(pose_error(probe_context))
    return {"pose_error_stop": float(stop), "pose_error_probe": float(np.mean(errors))}
