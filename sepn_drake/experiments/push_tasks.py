"""Push tasks (``diagrams/push_tasks*.yaml``): the arm's start, the box's start and goal
on the table, and the arm where the push that made the goal ended; a seeded generator and
the files' I/O.

A task's goal is reachable by construction: from its start the station is simulated
through one or two pushes (``control.push_scripted``'s executor: the Jacobian follower of
``object_scene.push_waypoints``, the plant's own contact), and the box's resting pose at
the end is the goal. A draw is kept where (the issue's rules, ``check_push_task``):

* the hand (the ``right_gripper`` frame) starts within ``HAND_RADIUS`` of the box's centre
  (horizontally), above the table, the arm touching neither the box nor the table;
* the arm's start lies in the data's sampling box (``data.motions.in_view_box``);
* the goal is ``GOAL_DISTANCE`` from the start and turned at most ``GOAL_ANGLE``;
* the box is in the camera's view at both ends.
"""


import argparse
import dataclasses
import re
from pathlib import Path

import numpy as np
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from ..config import (
    DIAGRAMS_DIR,
    NUM_JOINTS,
    ConfigError,
    StationConfig,
    dump_yaml,
    load_station_config,
    load_yaml,
)
from ..control.push_scripted import HAND_FRAME, PushController, PushPrimitive, close_push_loop
from ..data.motions import in_view_box
from ..files import write_atomically
from ..sim.camera import configured_camera_pose
from ..sim.object_scene import (
    arm_contacts,
    in_view,
    object_pose_in_world,
    planar_error,
    rest_pose,
    sample_placement,
    set_object_pose,
    yaw_of,
)
from ..sim.station import (
    arm_instance,
    joint_limits,
    make_station,
    set_arm_positions,
    station_plant,
)

HAND_RADIUS = 0.10              # m: the hand starts at most this far from the box (in x, y)
HAND_HEIGHT = (0.12, 0.18)      # m above the table top: the hand's start, clear of the box
HAND_TILT = np.radians(15.0)    # the fingers start within this of pointing straight down
GOAL_DISTANCE = (0.05, 0.15)    # m between the box's start and goal centres
GOAL_ANGLE = np.radians(30.0)   # rad: the goal is turned at most this from the start
FLAT_TILT = np.radians(5.0)     # a box tilted more than this has tipped: no goal
VIEW_MARGIN_PX = 1.0            # every corner of the box this far inside the image
PUSH_TIME_LIMIT = 30.0          # s of simulated time for a task's generating pushes
SETTLE_TIME = 0.3               # s the box rests after them before its pose is the goal


class PushTaskError(ValueError):
    """A push-task file or task cannot be used; the message names the file (or task) and
    the key."""


@dataclasses.dataclass
class PushTask:
    """One push task. Poses on the table are [x, y, yaw] (world, m and rad): the box rests
    there (``object_pose``)."""

    name: str = ""
    arm_start: list[float] = dataclasses.field(default_factory=list)    # 7 joints, rad
    object_start: list[float] = dataclasses.field(default_factory=list)  # x, y, yaw
    object_goal: list[float] = dataclasses.field(default_factory=list)   # x, y, yaw
    # The arm where the generating pushes ended (lifted above the box): the goal image's.
    arm_goal: list[float] = dataclasses.field(default_factory=list)
    # The generating pushes, for the record: [direction x, direction y, offset, distance,
    # finger pair x, finger pair y] each (control.push_scripted.PushPrimitive).
    pushes: list[list[float]] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class PushTaskSet:
    # How the tasks were made (for the record; loading does not regenerate them).
    seed: int = 0
    config: str = ""      # the station config they were made in
    draws: int = 0        # draws tried for them (the rest broke a rule)
    tasks: list[PushTask] = dataclasses.field(default_factory=list)


_LENGTHS = {"arm_start": NUM_JOINTS, "arm_goal": NUM_JOINTS, "object_start": 3,
            "object_goal": 3}


def load_push_tasks(path: str | Path = DIAGRAMS_DIR / "push_tasks.yaml") -> list[PushTask]:
    """The tasks of a push-task file; a ``ConfigError`` (unknown key, wrong type) or
    ``PushTaskError`` (wrong length, not finite, repeated name) naming the file and key."""
    task_set = load_yaml(path, PushTaskSet)
    if not task_set.tasks:
        raise PushTaskError(f"{path} holds no tasks (key tasks).")
    names = set()
    for i, task in enumerate(task_set.tasks):
        task.name = task.name or f"task{i}"
        if task.name in names:
            raise PushTaskError(f"{path}: tasks[{i}].name {task.name!r} is used twice.")
        names.add(task.name)
        for key, n in _LENGTHS.items():
            value = getattr(task, key)
            if len(value) != n:
                raise PushTaskError(f"{path}: tasks[{i}] ({task.name}).{key} must have {n} "
                                    f"values, got {len(value)}.")
            if not np.all(np.isfinite(value)):
                raise PushTaskError(f"{path}: tasks[{i}] ({task.name}).{key} = {value} must "
                                    "be finite numbers.")
    return task_set.tasks


def write_push_tasks(path: str | Path, task_set: PushTaskSet, header: str = "") -> None:
    """``task_set`` as YAML (``load_push_tasks`` reads it back), after a comment ``header``."""
    write_atomically(path, header + dump_yaml(task_set))


def object_pose(config: StationConfig, xy_yaw) -> np.ndarray:
    """The box's pose (4x4, world) resting on the table at [x, y, yaw]."""
    x, y, yaw = (float(v) for v in xy_yaw)
    return rest_pose(config.object, [x, y], yaw).GetAsMatrix4()


def table_pose(X_WO) -> list[float]:
    """[x, y, yaw] of a box pose (4x4)."""
    X = np.asarray(X_WO)
    return [float(X[0, 3]), float(X[1, 3]), yaw_of(X)]


def hand_position(station, q) -> np.ndarray:
    """The hand frame's origin (world) at arm positions q, on the station's kinematics."""
    plant = station_plant(station)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm_instance(plant), np.asarray(q, float))
    return plant.GetFrameByName(HAND_FRAME).CalcPoseInWorld(context).translation()


def start_contacts(station, task: PushTask, config: StationConfig) -> list[str]:
    """What the arm touches (``arm_contacts``) with the arm and the box at the task's start."""
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, task.arm_start)
    plant = station_plant(station)
    set_object_pose(plant, station.GetMutableSubsystemContext(plant, context),
                    object_pose(config, task.object_start))
    query = station.GetOutputPort("query_object").Eval(context)
    return arm_contacts(plant, query, arm_instance(plant))


def push_task_problem(config: StationConfig, station, task: PushTask) -> str:
    """'' when ``task`` keeps the rules (module docstring); else the first rule it breaks."""
    lower, upper = joint_limits(station)
    box_lo, box_hi = in_view_box(config, lower, upper)
    q0 = np.asarray(task.arm_start, float)
    if np.any(q0 < box_lo - 1e-6) or np.any(q0 > box_hi + 1e-6):
        return "arm_start leaves the sampling box (data.motions.in_view_box)"
    qg = np.asarray(task.arm_goal, float)
    if np.any(qg < lower - 1e-6) or np.any(qg > upper + 1e-6):
        return "arm_goal leaves the joint limits"
    X0, Xg = object_pose(config, task.object_start), object_pose(config, task.object_goal)
    hand = hand_position(station, q0)
    reach = float(np.linalg.norm(hand[:2] - X0[:2, 3]))
    if reach > HAND_RADIUS:
        return f"the hand starts {reach:.3f} m from the box (at most {HAND_RADIUS})"
    if hand[2] <= config.object.table.top_z:
        return "the hand starts below the table top"
    hits = start_contacts(station, task, config)
    if hits:
        return f"the arm starts touching {sorted(set(hits))}"
    distance, angle = planar_error(X0, Xg)
    if not GOAL_DISTANCE[0] <= distance <= GOAL_DISTANCE[1]:
        return f"the goal is {distance:.3f} m from the start (not in {GOAL_DISTANCE})"
    if angle > GOAL_ANGLE:
        return f"the goal is turned {np.degrees(angle):.1f} deg (more than 30)"
    for key, X in (("object_start", X0), ("object_goal", Xg)):
        if not in_view(config, X, VIEW_MARGIN_PX):
            return f"{key}: the box is out of the camera's view"
    return ""


def check_push_task(config: StationConfig, station, task: PushTask) -> None:
    """A ``PushTaskError`` naming the task and the rule it breaks, if it breaks one."""
    problem = push_task_problem(config, station, task)
    if problem:
        raise PushTaskError(f"{task.name}: {problem}.")


def goal_depth_image(station, context, task: PushTask, config: StationConfig):
    """The goal scene's images: the arm at ``arm_goal``, the box at ``object_goal`` (in
    ``context``, the station's own, which keeps them). Returns (the model's
    ``camera.point_cloud_image`` (3, h, w), the sensor's depth (H, W), metres)."""
    set_arm_positions(station, context, task.arm_goal)
    plant = station_plant(station)
    set_object_pose(plant, station.GetMutableSubsystemContext(plant, context),
                    object_pose(config, task.object_goal))
    cloud = np.array(station.GetOutputPort("camera.point_cloud_image").Eval(context),
                     copy=True)
    depth = np.array(station.GetOutputPort("sensor.depth_image").Eval(context).data[:, :, 0],
                     copy=True)
    return cloud, depth


class _Sequence:
    """A planner that makes the given pushes in order, then stops."""

    def __init__(self, primitives):
        self.primitives = list(primitives)

    def __call__(self, X_WO, X_goal, q, pushes):
        return self.primitives[pushes] if pushes < len(self.primitives) else None


class PushTaskGenerator:
    """Draws push tasks in one station (built once; a fresh Context per draw)."""

    def __init__(self, config: StationConfig):
        if config.object is None:
            raise PushTaskError("push tasks need a station config with an object: key "
                                "(diagrams/push.yaml).")
        self.config = config
        builder = DiagramBuilder()
        self.station = builder.AddNamedSystem("station", make_station(config))
        plant = station_plant(self.station)
        self.plant, self.instance = plant, arm_instance(plant)
        self.limits = joint_limits(self.station)
        self.box = in_view_box(config, *self.limits)
        self.sequence = _Sequence([])
        X_WC = configured_camera_pose(config.camera)
        self.controller = builder.AddNamedSystem("push", PushController(
            plant, self.instance, self.limits, config.object, self.sequence, X_WC,
            config.camera.fps))
        close_push_loop(builder, self.station, self.controller)
        self.diagram = builder.Build()
        self._ik_context = plant.CreateDefaultContext()

    def start_configuration(self, hand, q_guess) -> np.ndarray | None:
        """An arm configuration in the sampling box with the hand at ``hand`` (world,
        within 5 mm) pointing down (within ``HAND_TILT``), near ``q_guess``; None where IK
        finds none."""
        plant, context = self.plant, self._ik_context
        ik = InverseKinematics(plant, context, with_joint_limits=True)
        frame = plant.GetFrameByName(HAND_FRAME)
        ik.AddPositionConstraint(frame, np.zeros(3), plant.world_frame(), hand - 0.005,
                                 hand + 0.005)
        ik.AddAngleBetweenVectorsConstraint(frame, [0.0, 0.0, 1.0], plant.world_frame(),
                                            [0.0, 0.0, -1.0], 0.0, HAND_TILT)
        prog, q = ik.get_mutable_prog(), ik.q()
        full = plant.GetPositions(context)
        arm = np.zeros(plant.num_positions(), bool)
        arm[plant.GetPositionsFromArray(self.instance, np.arange(len(full))).astype(int)] = True
        # The box's free body stays where it is; the arm stays in the sampling box.
        lo, hi = full.copy(), full.copy()
        lo[arm], hi[arm] = self.box
        prog.AddBoundingBoxConstraint(lo, hi, q)
        guess = full.copy()
        guess[arm] = q_guess
        prog.AddQuadraticErrorCost(np.diag(arm.astype(float)), guess, q)
        prog.SetInitialGuess(q, guess)
        result = Solve(prog)
        if not result.is_success():
            return None
        return np.clip(result.GetSolution(q)[arm], *self.box)

    def draw(self, rng: np.random.Generator, name: str) -> tuple[PushTask | None, str]:
        """One draw: (the task, '') or (None, the rule it broke)."""
        config, obj = self.config, self.config.object
        xy, yaw = sample_placement(obj, rng)
        X0 = rest_pose(obj, xy, yaw).GetAsMatrix4()
        bearing = rng.uniform(0.0, 2 * np.pi)
        radius = HAND_RADIUS * np.sqrt(rng.uniform(0.0, 0.9))  # uniform over the disc
        hand = np.array([xy[0] + radius * np.cos(bearing), xy[1] + radius * np.sin(bearing),
                         obj.table.top_z + rng.uniform(*HAND_HEIGHT)])
        q_nominal = np.clip(np.asarray(config.sampling.center, float), *self.box)
        q0 = self.start_configuration(hand, q_nominal)
        if q0 is None:
            return None, "no arm start (IK)"
        primitives = self._draw_pushes(rng)
        task = PushTask(name=name, arm_start=np.round(q0, 5).tolist(),
                        object_start=np.round([xy[0], xy[1], yaw], 5).tolist())
        if start_contacts(self.station, task, config):
            return None, "the arm starts touching"
        X_end, q_end = self.simulate(q0, X0, primitives)
        tilt = np.arccos(np.clip(X_end[2, 2], -1.0, 1.0))
        if tilt > FLAT_TILT:
            return None, "the box tipped"
        task.object_goal = np.round(table_pose(X_end), 5).tolist()
        task.arm_goal = np.round(q_end, 5).tolist()
        task.pushes = [[round(float(v), 5) for v in (*p.direction, p.offset, p.distance,
                                                      *p.across)] for p in primitives]
        problem = push_task_problem(config, self.station, task)
        return (None, problem) if problem else (task, "")

    @staticmethod
    def _draw_pushes(rng) -> list[PushPrimitive]:
        """One push (in two draws of three) or two, each along a random direction, off
        centre, the finger pair turned up to 0.5 rad from square to the push (the box
        turns flush with it)."""
        count = 1 if rng.random() < 2 / 3 else 2
        primitives = []
        for _ in range(count):
            theta = rng.uniform(0.0, 2 * np.pi)
            d = np.array([np.cos(theta), np.sin(theta)])
            turn = rng.uniform(-0.5, 0.5)
            across = np.array([-np.sin(theta + turn), np.cos(theta + turn)])
            distance = rng.uniform(0.06, 0.15) if count == 1 else rng.uniform(0.04, 0.1)
            primitives.append(PushPrimitive(direction=tuple(d), offset=rng.uniform(-0.5, 0.5),
                                            distance=distance, across=tuple(across)))
        return primitives

    def simulate(self, q0, X0, primitives) -> tuple[np.ndarray, np.ndarray]:
        """The box's resting pose (4x4) and the arm's positions after ``primitives`` from
        the arm at q0 and the box at X0."""
        self.sequence.primitives = list(primitives)
        context = self.diagram.CreateDefaultContext()
        station_context = self.station.GetMyMutableContextFromRoot(context)
        set_arm_positions(self.station, station_context, q0)
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        set_object_pose(self.plant, plant_context, X0)
        simulator = Simulator(self.diagram, context)
        controller_context = self.controller.GetMyMutableContextFromRoot(context)
        # The pushes are fixed (none stops at a goal): the start stands in for one.
        self.controller.set_goal(controller_context, X0)
        simulator.Initialize()
        t = 0.0
        while t < PUSH_TIME_LIMIT and self.controller.state(controller_context).phase != "done":
            t += 0.25
            simulator.AdvanceTo(t)
        simulator.AdvanceTo(t + SETTLE_TIME)
        return (object_pose_in_world(self.plant, plant_context),
                self.plant.GetPositions(plant_context, self.instance))


def generate_push_tasks(config: StationConfig, n: int = 11, seed: int = 2018,
                        config_name: str = "", max_draws: int | None = None,
                        log=None) -> PushTaskSet:
    """``n`` push tasks keeping the rules, deterministic for a seed (draw after draw from
    one generator); a ``PushTaskError`` after ``max_draws`` draws (default 20 n)."""
    generator = PushTaskGenerator(config)
    rng = np.random.default_rng(seed)
    tasks, draws, rejected = [], 0, {}
    max_draws = max_draws or 20 * n
    while len(tasks) < n:
        if draws >= max_draws:
            raise PushTaskError(f"only {len(tasks)} of {n} push tasks after {draws} draws "
                                f"(rejected: {rejected}).")
        draws += 1
        task, why = generator.draw(rng, f"task{len(tasks)}")
        if task is None:
            rule = re.sub(r"-?\d[\d.]*", "#", why)  # the rule, without this draw's numbers
            rejected[rule] = rejected.get(rule, 0) + 1
            continue
        tasks.append(task)
        if log is not None:
            distance, angle = planar_error(object_pose(config, task.object_start),
                                           object_pose(config, task.object_goal))
            log(f"{task.name}: draw {draws}, goal {distance:.3f} m and "
                f"{np.degrees(angle):.1f} deg away, {len(task.pushes)} push(es)")
    if log is not None:
        log(f"rejected draws: {rejected}")
    return PushTaskSet(seed=seed, config=config_name, draws=draws, tasks=tasks)


def main(argv=None) -> None:
    """Writes a push-task file (deterministic for a seed)."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "push.yaml"))
    parser.add_argument("--out", default=str(DIAGRAMS_DIR / "push_tasks.yaml"))
    parser.add_argument("--seed", type=int, default=2018)
    parser.add_argument("--n", "-n", type=int, default=11)
    args = parser.parse_args(argv)
    try:
        config = load_station_config(args.config)
    except ConfigError as e:
        parser.error(str(e))
    name = Path(args.config).name
    task_set = generate_push_tasks(config, args.n, args.seed, name, log=print)
    header = ("# Push tasks: the arm's start (rad, s0..w2), the box's start and goal on the "
              "table ([x, y, yaw],\n# world, m and rad) and the arm where the pushes that "
              "made the goal ended. Made by\n# `python -m sepn_drake.experiments.push_tasks "
              f"--config diagrams/{name} --n {args.n} --seed {args.seed}`:\n# each goal is "
              "where one or two simulated pushes from the start left the box, 5-15 cm and\n"
              "# at most 30 degrees from it, both in view, the hand starting within 10 cm of "
              "the box,\n# touching nothing (sepn_drake.experiments.push_tasks).\n")
    write_push_tasks(args.out, task_set, header)
    print(f"wrote {args.out}: {len(task_set.tasks)} tasks from {task_set.draws} draws")


if __name__ == "__main__":
    main()
