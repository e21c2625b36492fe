"""Closed-loop push runs: the station from ``diagrams/push.yaml`` (or its noisy form
``diagrams/push_noisy.yaml``) and a push controller composed in one Diagram, one task at a
time; and sweeps over a push-task file.

A controller is built by a function ``build(config, station) -> System`` (``CONTROLLERS``
by name, ``register_controller`` to add one, or pass the function itself). Its input ports
are connected by name:

===========================  =================================================================
controller input              from
===========================  =================================================================
``object_pose_in_camera``     station ``object.pose_in_camera`` (4x4, the true box pose, camera)
``position_measured``         station ``baxter.position_measured`` (7, rad)
``velocity_measured``         station ``baxter.velocity_measured`` (7, rad/s)
``point_cloud``               station ``camera.point_cloud_image`` ((3, h, w), camera frame)
``depth_image``               station ``camera.depth_image`` (h, w)
``goal_point_cloud``          fixed: the goal scene's point cloud (``goal_depth_image``)
===========================  =================================================================

Its output ``velocity_command`` (7, rad/s) drives station ``baxter.velocity_command``. A
controller with ``set_goal(context, X_WO_goal)`` is given the box's goal pose (world, 4x4);
one with an output ``done`` ends the run when it reads 1; one with
``step_seconds(context)`` (wall time of each step) has its control rate recorded.

A run succeeds when the box ends within ``POSITION_TOLERANCE`` (2 cm) and
``ANGLE_TOLERANCE`` (10 degrees) of its goal (``planar_error``); ``failure_class`` says
why one did not.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from ..config import DIAGRAMS_DIR, ConfigError, StationConfig, dump_yaml, load_station_config
from ..control.push_scripted import ANGLE_TOLERANCE, POSITION_TOLERANCE, ScriptedPush
from ..control.push_servo import PushServo, PushServoConfig
from ..control.runtimes import compute_threads
from ..files import write_atomically
from ..sim.camera import configured_camera_pose
from ..sim.object_scene import in_view, object_pose_in_world, planar_error, set_object_pose
from ..sim.station import (
    arm_instance,
    jitter_camera,
    joint_limits,
    make_station,
    set_arm_positions,
    set_noise_seeds,
    station_plant,
)
from .push_tasks import (
    PushTask,
    PushTaskError,
    check_push_task,
    goal_depth_image,
    load_push_tasks,
    object_pose,
    table_pose,
)

TIME_LIMIT = 20.0     # s of simulated time a run may take
LOG_PERIOD = 0.1      # s between the recorded poses of the box (and the checks)
SETTLE_TIME = 0.3     # s the box rests after the controller is done, before the verdict
NEAR_MISS = 2.0       # a failure within this many tolerances (both) is a near miss
PROGRESS = 0.75       # a run whose cost ends above this fraction of its start made none
FAILURE_CLASSES = ("converged", "near_miss", "object_lost", "no_progress", "stopped",
                   "timeout")

# Controller input -> station output port (module docstring).
STATION_INPUTS = {
    "object_pose_in_camera": "object.pose_in_camera",
    "position_measured": "baxter.position_measured",
    "joint_angles": "baxter.position_measured",
    "velocity_measured": "baxter.velocity_measured",
    "point_cloud": "camera.point_cloud_image",
    "depth_image": "camera.depth_image",
}
GOAL_INPUTS = ("goal_point_cloud", "goal_joint_angles")

ControllerBuilder = Callable[[StationConfig, object], object]


def scripted_controller(config: StationConfig, station):
    plant = station_plant(station)
    return ScriptedPush(plant, arm_instance(plant), joint_limits(station), config.object,
                        configured_camera_pose(config.camera), config.camera.fps)


def _oracle_controller(config: StationConfig, station):
    from .push_oracle import oracle_controller

    return oracle_controller(config, station)


CONTROLLERS: dict[str, ControllerBuilder] = {"scripted": scripted_controller,
                                             "oracle": _oracle_controller}


def learned_controller(checkpoint, servo: PushServoConfig | None = None) -> ControllerBuilder:
    """The learned push servo (``control.push_servo.PushServo``) of an object-scene
    SE3-Pose-Net checkpoint, as a controller builder; the net is loaded once."""
    from ..learning.checkpoints import load_model

    net, loaded = load_model(checkpoint)
    servo = servo or PushServoConfig()

    def build(config: StationConfig, station):
        return PushServo(net, loaded, config, station_plant(station), servo)

    build.__name__ = f"learned:{Path(checkpoint).name}"
    return build


def register_controller(name: str, build: ControllerBuilder) -> None:
    """Adds a controller by name (for ``run_push_task``, the sweep and the CLI)."""
    CONTROLLERS[name] = build


def controller_builder(controller: str | ControllerBuilder) -> ControllerBuilder:
    if callable(controller):
        return controller
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown push controller {controller!r}; the known ones are "
                         f"{', '.join(sorted(CONTROLLERS))} (register_controller adds one).")
    return CONTROLLERS[controller]


class PushLoop:
    """The station and a controller in one Diagram, and the parts a run reaches into."""

    def __init__(self, config: StationConfig, controller: str | ControllerBuilder,
                 noise_seed: int = 0, meshcat=None):
        builder = DiagramBuilder()
        self.config = config
        self.meshcat = meshcat  # the replay's: the arm, the table and the box
        self.station = builder.AddNamedSystem(
            "station", make_station(config, meshcat=meshcat, noise_seed=noise_seed,
                                    render_hidden_bodies=False))
        self.controller = builder.AddNamedSystem(
            "controller", controller_builder(controller)(config, self.station))
        self.goal_inputs = []
        for i in range(self.controller.num_input_ports()):
            port = self.controller.get_input_port(i)
            name = port.get_name()
            if name in STATION_INPUTS:
                builder.Connect(self.station.GetOutputPort(STATION_INPUTS[name]), port)
            elif name in GOAL_INPUTS:
                self.goal_inputs.append(builder.ExportInput(port, name))
            else:
                raise ValueError(f"push controller input {name!r} is none of "
                                 f"{', '.join([*STATION_INPUTS, *GOAL_INPUTS])} "
                                 "(experiments.push_loop): rename it or add it there.")
        builder.Connect(self.controller.GetOutputPort("velocity_command"),
                        self.station.GetInputPort("baxter.velocity_command"))
        self.diagram = builder.Build()
        self.plant = station_plant(self.station)
        self.has_done = self.controller.HasOutputPort("done")


def object_lost(config: StationConfig, X_WO) -> str:
    """'' while the box is on the table, upright and in view; else what happened."""
    obj, X = config.object, np.asarray(X_WO)
    table = obj.table
    if (abs(X[0, 3] - table.center[0]) > 0.5 * table.size[0]
            or abs(X[1, 3] - table.center[1]) > 0.5 * table.size[1]
            or X[2, 3] < table.top_z):
        return "off the table"
    if X[2, 2] < np.cos(np.radians(30.0)):
        return "tipped over"
    if not in_view(config, X):
        return "out of view"
    return ""


def failure_class(record: dict) -> str:
    """"converged" for a success; else "object_lost" (off the table, tipped, out of
    view), "near_miss" (within twice the tolerances), "no_progress" (the cost, m + 0.1
    rad, ends above ``PROGRESS`` of where it started), "stopped" (the controller ended
    short of the goal) or "timeout" (the time limit ended it)."""
    if record["success"]:
        return "converged"
    if record["lost"]:
        return "object_lost"
    if (record["position_error"] < NEAR_MISS * POSITION_TOLERANCE
            and np.radians(record["angle_error_deg"]) < NEAR_MISS * ANGLE_TOLERANCE):
        return "near_miss"
    start = record["initial_position_error"] + 0.1 * np.radians(
        record["initial_angle_error_deg"])
    end = record["position_error"] + 0.1 * np.radians(record["angle_error_deg"])
    if end > PROGRESS * start:
        return "no_progress"
    return "stopped" if record["controller_done"] else "timeout"


def run_push_task(config: StationConfig, task: PushTask,
                  controller: str | ControllerBuilder = "scripted",
                  time_limit: float = TIME_LIMIT, loop: PushLoop | None = None,
                  meshcat=None) -> dict:
    """Runs ``task`` closed-loop for at most ``time_limit`` s (simulated) and returns its
    record (module docstring; ``failure_class``). ``loop``: a ``PushLoop`` to reuse (one
    per controller and config)."""
    seed = zlib.crc32(task.name.encode())  # each task its own, repeatable, sensor noise
    loop = loop or PushLoop(config, controller, seed, meshcat)
    check_push_task(config, loop.station, task)
    run = _PushRun(loop, loop.diagram.CreateDefaultContext())
    # In this order: the jittered camera renders the goal's image, which poses the scene at
    # the goal; the start then resets it.
    if config.noise.enabled:
        _seed_the_noisy_sensor(run, config, seed)
    X_goal = _give_the_goal(run, config, task)
    X_start = _place_at_the_start(run, config, task)
    outcome = _simulate(run, config, time_limit)
    record = _push_record(run, config, task, controller, time_limit, outcome, X_start, X_goal)
    record["failure"] = failure_class(record)
    return record


class _PushRun:
    """One run of a ``PushLoop``: its diagram's Context and the station's, controller's and
    plant's Contexts inside it."""

    def __init__(self, loop: PushLoop, context):
        self.loop, self.context = loop, context
        self.station_context = loop.station.GetMyMutableContextFromRoot(context)
        self.controller_context = loop.controller.GetMyMutableContextFromRoot(context)
        self.plant_context = loop.plant.GetMyMutableContextFromRoot(context)


@dataclasses.dataclass
class _PushOutcome:
    """What the simulation of a run ended with."""

    trajectory: list  # [t (s), x, y, yaw] of the box every LOG_PERIOD (world, m and rad)
    time: float       # s simulated
    lost: str         # object_lost's verdict at the end ('' while the box is fine)
    done: bool        # the controller said it was done
    wall: float       # s of wall clock the simulation took


def _seed_the_noisy_sensor(run: _PushRun, config: StationConfig, seed: int) -> None:
    """The task's own depth and command noise, and its camera jitter."""
    set_noise_seeds(run.loop.station, run.station_context, seed, seed + 1)
    jitter_camera(run.loop.station, run.station_context, config.noise,
                  np.random.default_rng(seed))


def _give_the_goal(run: _PushRun, config: StationConfig, task: PushTask) -> np.ndarray:
    """Fixes the controller's goal inputs (the goal scene's point cloud, the arm's goal)
    and hands it the box's goal pose where it takes one; returns that pose (world)."""
    loop, context = run.loop, run.context
    X_goal = object_pose(config, task.object_goal)
    if loop.goal_inputs:
        # Rendered before the start is placed: goal_depth_image poses the scene at the goal.
        cloud, _ = goal_depth_image(loop.station, run.station_context, task, config)
        for port in loop.goal_inputs:
            port = loop.diagram.get_input_port(port)
            port.FixValue(context, cloud if port.get_name() == "goal_point_cloud"
                          else np.asarray(task.arm_goal, float))
    if hasattr(loop.controller, "set_goal"):
        loop.controller.set_goal(run.controller_context, X_goal)
    return X_goal


def _place_at_the_start(run: _PushRun, config: StationConfig, task: PushTask) -> np.ndarray:
    """The arm at rest at the task's start, the box at its start pose; returns that pose."""
    set_arm_positions(run.loop.station, run.station_context, task.arm_start)
    X_start = object_pose(config, task.object_start)
    set_object_pose(run.loop.plant, run.plant_context, X_start)
    return X_start


def _simulate(run: _PushRun, config: StationConfig, time_limit: float) -> _PushOutcome:
    """Advances the loop ``LOG_PERIOD`` at a time, logging the box's pose, until the time
    limit, the box is lost or the controller is done (then ``SETTLE_TIME`` more, for the
    box to come to rest); into a Meshcat replay where the loop has a Meshcat."""
    loop = run.loop
    simulator = Simulator(loop.diagram, run.context)
    simulator.Initialize()
    trajectory, lost, done = [], "", False
    t = 0.0
    start = time.perf_counter()

    def log(t):
        X = object_pose_in_world(loop.plant, run.plant_context)
        trajectory.append([round(t, 3), *np.round(table_pose(X), 5).tolist()])
        return X

    log(0.0)
    if loop.meshcat is not None:
        loop.meshcat.StartRecording(frames_per_second=30.0)
    while t < time_limit - 1e-9:
        t = min(t + LOG_PERIOD, time_limit)
        with compute_threads(1):  # a learned servo's matmuls: one BLAS thread (runtimes)
            simulator.AdvanceTo(t)
        X = log(t)
        lost = object_lost(config, X)
        done = loop.has_done and loop.controller.GetOutputPort("done").Eval(
            run.controller_context)[0] > 0.5
        if lost or done:
            break
    if done:
        t += SETTLE_TIME
        simulator.AdvanceTo(t)
        X = log(t)
        lost = object_lost(config, X)
    wall = time.perf_counter() - start
    if loop.meshcat is not None:
        loop.meshcat.StopRecording()
        loop.meshcat.PublishRecording()
    return _PushOutcome(trajectory, t, lost, done, wall)


def _push_record(run: _PushRun, config: StationConfig, task: PushTask,
                 controller: str | ControllerBuilder, time_limit: float,
                 outcome: _PushOutcome, X_start, X_goal) -> dict:
    """The run's record (module docstring), all but its ``failure`` class: the box's errors
    at the end and at the start, and what the controller reports of itself."""
    loop, controller_context = run.loop, run.controller_context
    name = controller if isinstance(controller, str) else getattr(controller, "__name__",
                                                                  "custom")
    t, lost, done = outcome.time, outcome.lost, outcome.done
    X_final = object_pose_in_world(loop.plant, run.plant_context)
    distance, angle = planar_error(X_final, X_goal)
    distance0, angle0 = planar_error(X_start, X_goal)
    steps = loop.controller.step_seconds(controller_context) \
        if hasattr(loop.controller, "step_seconds") else []
    state = loop.controller.state(controller_context) \
        if hasattr(loop.controller, "state") else None
    record = {
        "task": task.name, "controller": name, "noisy": bool(config.noise.enabled),
        "success": bool(distance < POSITION_TOLERANCE and angle < ANGLE_TOLERANCE
                        and not lost),
        "position_error": distance, "angle_error_deg": float(np.degrees(angle)),
        "initial_position_error": distance0, "initial_angle_error_deg":
            float(np.degrees(angle0)),
        "time_s": round(t, 3), "time_limit_s": time_limit, "controller_done": bool(done),
        "lost": lost,
        "stop_reason": getattr(state, "reason", ""),
        "pushes": getattr(state, "pushes", None),
        "controller_failed": bool(getattr(state, "failed", False)),
        "control_hz": float(1.0 / np.mean(steps)) if steps else float("nan"),
        "step_ms_mean": float(1e3 * np.mean(steps)) if steps else float("nan"),
        "step_ms_max": float(1e3 * np.max(steps)) if steps else float("nan"),
        "steps": len(steps),
        "wall_s": outcome.wall,
        "final_object": np.round(table_pose(X_final), 5).tolist(),
        "goal_object": list(task.object_goal),
        # [t (s), x, y, yaw] of the box every LOG_PERIOD (world, m and rad)
        "trajectory": outcome.trajectory,
    }
    planner = getattr(loop.controller, "planner", None)
    if planner is not None and hasattr(planner, "evaluations"):
        record["model_evaluations"] = list(planner.evaluations)
        # (cost before the push, the cost the model predicted after it), m + 0.1 rad
        record["model_costs"] = [list(c) for c in planner.costs]
    return record


def _settings(config: StationConfig, controller: str, tasks_path, time_limit) -> dict:
    return {"controller": controller, "config": dump_yaml(config),
            "tasks": str(tasks_path), "time_limit": time_limit}


def read_results(out: Path) -> list[dict]:
    path = Path(out) / "results.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def run_push_sweep(tasks_path, controller, config_path, out_dir,
                   time_limit: float = TIME_LIMIT, task_names=None, log=print,
                   settings_extra: dict | None = None, replays: bool = False) -> list[dict]:
    """Runs every task of ``tasks_path`` (or those named) that ``out_dir`` does not hold
    finished, appending each record to ``results.jsonl`` as it ends, then writes
    ``summary.md`` over them all. A folder holding runs of other settings is refused."""
    tasks = load_push_tasks(tasks_path)
    if task_names:
        unknown = sorted(set(task_names) - {t.name for t in tasks})
        if unknown:
            raise PushTaskError(f"--task-names {' '.join(unknown)}: not in {tasks_path}.")
        tasks = [t for t in tasks if t.name in set(task_names)]
    config = load_station_config(config_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = controller if isinstance(controller, str) else controller.__name__
    settings = {**_settings(config, name, tasks_path, time_limit), **(settings_extra or {})}
    settings_path = out / "settings.json"
    done = read_results(out)
    if done and settings_path.exists() and json.loads(settings_path.read_text()) != settings:
        raise ValueError(f"{out} holds push runs of other settings (controller, station "
                         "config, tasks or time limit; settings.json): sweep into a new "
                         f"--out folder, or delete {out} to redo it.")
    write_atomically(settings_path, json.dumps(settings, indent=1))
    finished = {r["task"] for r in done}
    start = time.perf_counter()
    with open(out / "results.jsonl", "a") as results:
        for task in tasks:
            if task.name in finished:
                continue
            # A loop of its own per task: a controller's state outside the Context (the
            # oracle's planner) starts afresh.
            meshcat = None
            if replays:
                from pydrake.geometry import StartMeshcat

                meshcat = StartMeshcat()
                meshcat.Delete()
            record = run_push_task(config, task, controller, time_limit, meshcat=meshcat)
            if meshcat is not None:
                (out / "replays").mkdir(exist_ok=True)
                write_atomically(out / "replays" / f"{task.name}.html", meshcat.StaticHtml())
            results.write(json.dumps(record) + "\n")
            results.flush()
            if log is not None:
                log(f"{task.name}: {record['failure']}, {record['position_error'] * 100:.1f} "
                    f"cm, {record['angle_error_deg']:.1f} deg, {record['time_s']:.1f} s sim, "
                    f"{record['wall_s']:.1f} s wall")
    records = read_results(out)
    convergence_figure(records, out / "convergence.png", name)
    write_atomically(out / "summary.md", summary_markdown(
        records, name, str(config_path), str(tasks_path),
        time.perf_counter() - start))
    return records


def convergence_figure(records: list[dict], path: Path, controller: str) -> None:
    """The box's distance (cm) and angle (degrees) to its goal against time, one line a
    task, the tolerances dashed: the push analog of the arm sweeps' convergence.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..files import save_figure

    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    for r in records:
        X_goal = np.array(r["goal_object"], float)
        log = np.array(r["trajectory"], float)  # t, x, y, yaw
        if not len(log):
            continue
        distance = 100 * np.linalg.norm(log[:, 1:3] - X_goal[:2], axis=1)
        turn = np.degrees(np.abs((log[:, 3] - X_goal[2] + np.pi) % (2 * np.pi) - np.pi))
        style = "-" if r["success"] else ":"
        left.plot(log[:, 0], distance, style, lw=1)
        right.plot(log[:, 0], turn, style, lw=1)
    left.axhline(100 * POSITION_TOLERANCE, color="k", ls="--", lw=0.8)
    right.axhline(np.degrees(ANGLE_TOLERANCE), color="k", ls="--", lw=0.8)
    left.set(xlabel="time (s)", ylabel="box to goal (cm)")
    right.set(xlabel="time (s)", ylabel="box's yaw to goal (deg)")
    successes = sum(r["success"] for r in records)
    figure.suptitle(f"{controller}: {successes}/{len(records)} pushed within tolerance "
                    "(solid: success, dotted: failure)")
    figure.tight_layout()
    save_figure(figure, path)
    plt.close(figure)


def summary_markdown(records: list[dict], controller: str, config_path: str,
                     tasks_path: str, wall_s: float = float("nan")) -> str:
    """Successes x/N, failure classes, median errors, time and control rate; a row per
    task."""
    n = len(records)
    successes = sum(r["success"] for r in records)
    counts = {c: sum(r["failure"] == c for r in records) for c in FAILURE_CLASSES}

    def med(key):
        return float(np.median([r[key] for r in records])) if records else float("nan")

    lines = [f"# Push sweep: {controller}", "",
             f"- station config: `{config_path}`; tasks: `{tasks_path}`",
             f"- successes: **{successes}/{n}** (box within {POSITION_TOLERANCE * 100:.0f} cm "
             f"and {np.degrees(ANGLE_TOLERANCE):.0f} deg of its goal)",
             "- failure classes: " + ", ".join(f"{c} {k}" for c, k in counts.items()),
             f"- median final error: {med('position_error') * 100:.2f} cm, "
             f"{med('angle_error_deg'):.2f} deg (start: "
             f"{med('initial_position_error') * 100:.2f} cm, "
             f"{med('initial_angle_error_deg'):.2f} deg)",
             f"- median time: {med('time_s'):.1f} s simulated, {med('wall_s'):.1f} s wall a "
             f"task; median control rate {med('control_hz'):.0f} Hz (wall clock of a "
             f"controller step)",
             f"- wall time: {sum(r['wall_s'] for r in records):.0f} s over the runs; this "
             f"command: {wall_s:.0f} s",
             "", "| task | class | position error (cm) | angle error (deg) | start (cm, deg) "
             "| pushes | sim time (s) | wall (s) | control Hz | stop reason |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        lines.append(
            f"| {r['task']} | {r['failure']} | {r['position_error'] * 100:.2f} | "
            f"{r['angle_error_deg']:.2f} | {r['initial_position_error'] * 100:.1f}, "
            f"{r['initial_angle_error_deg']:.1f} | {r['pushes']} | {r['time_s']:.1f} | "
            f"{r['wall_s']:.1f} | {r['control_hz']:.0f} | {r['stop_reason'] or r['lost']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    """Runs a push controller on every task of a push-task file."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--tasks", default=str(DIAGRAMS_DIR / "push_tasks_dev_seed8.yaml"))
    parser.add_argument("--controller", default="scripted")
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "push.yaml"),
                        help="station config (diagrams/push_noisy.yaml: the noisy sensor)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--time-limit", type=float, default=TIME_LIMIT)
    parser.add_argument("--task-names", nargs="*")
    parser.add_argument("--model", help="with --controller learned: an object-scene "
                        "SE3-Pose-Net checkpoint (models/checkpoints/push/*.pt)")
    parser.add_argument("--replays", action="store_true",
                        help="write a Meshcat replay (HTML) of every run into OUT/replays")
    parser.add_argument("--servo", nargs="*", default=[], metavar="KEY=VALUE",
                        help="PushServoConfig settings of the learned servo (seed=1 ...)")
    args = parser.parse_args(argv)
    extra = {}
    controller = args.controller
    if controller == "learned":
        if not args.model:
            parser.error("--controller learned needs --model CKPT")
        servo = PushServoConfig()
        for item in args.servo:
            key, _, value = item.partition("=")
            if not hasattr(servo, key) or not value:
                parser.error(f"--servo {item}: not KEY=VALUE of a PushServoConfig setting "
                             f"({', '.join(servo.__dataclass_fields__)})")
            setattr(servo, key, type(getattr(servo, key))(value))
        controller = learned_controller(args.model, servo)
        extra = {"model": str(args.model), "servo": dataclasses.asdict(servo)}
    elif controller not in CONTROLLERS:
        parser.error(f"--controller {args.controller}: one of learned, "
                     f"{', '.join(sorted(CONTROLLERS))}")
    try:
        records = run_push_sweep(args.tasks, controller, args.config, args.out,
                                 args.time_limit, args.task_names, settings_extra=extra,
                                 replays=args.replays)
    except (ConfigError, PushTaskError, ValueError) as e:
        parser.error(str(e))
    print(f"{sum(r['success'] for r in records)}/{len(records)} successes; "
          f"{args.out}/summary.md")


if __name__ == "__main__":
    main()
