"""What each part of one closed-loop servo period costs: simulate, render, resize, encoder,
controller. The main job reports it beside its control rate, and the benchmark's loop rows
(``scripts/benchmark.py``) measure it at other resolutions, so a user can see what a real
camera (no simulation, no software rendering) would leave."""

import statistics
import time

import numpy as np
import torch
from pydrake.systems.analysis import Simulator

from ..config import load_station_config
from ..control.runtimes import compute_threads
from ..control.servo_config import ServoConfig
from ..control.servo_logic import ServoLogic, ServoState
from ..control.servo_models import GoalRelativeGoal, LearnedPoses, LearnedTransition
from ..learning.goal_relative import untrained
from ..learning.models import ModelConfig, build_model
from ..sim.station import set_arm_positions
from .closed_loop import make_servo_station, observe

LOOP_PARTS = ("simulate", "render", "resize", "encoder", "controller")


def _loop_station(config_path, height: int, width: int, sensor) -> tuple:
    """The servo's station at the model's (height, width) from a ``sensor`` (H, W) or one
    ray a pixel (None), in a simulator: (config, station, simulator, its context)."""
    config = load_station_config(config_path)
    config.camera.height, config.camera.width = height, width
    config.camera.sensor_height, config.camera.sensor_width = sensor or (0, 0)
    station = make_servo_station(config)
    simulator = Simulator(station)
    return config, station, simulator, simulator.get_mutable_context()


def closed_loop_parts(config_path, height: int, width: int, sensor=(240, 320),
                      frames: int = 50, threads: int = 1, net=None,
                      goal_relative: bool = False) -> dict:
    """Median ms over ``frames`` periods of each part: ``simulate`` (the station's dynamics
    over one period under the last command), ``render`` (the depth image at the ``sensor``
    resolution (H, W): the servo's only image, no label image), ``resize`` (to the model's
    height x width point cloud), ``encoder`` (the pose path) and ``controller``
    (finite-difference rollouts and the solve), as the main job's loop runs them, with the
    servo's defaults (precision "auto", eager, ``threads``) and the SE3-Pose-Net ``net``
    (default an untrained narrow one: speed does not depend on the weights), its command
    applied to the arm. Also medians of sums over the same periods: ``total`` (all parts),
    ``sensor`` (render + resize + encoder + controller: a sensor feeding the model, no
    simulation) and ``real_camera`` (resize + encoder + controller: what is left where a
    real camera delivers the image). ``bound``: the part that takes the largest share of
    the period (what to make faster first). Wall-clock ms, as the user sees them.
    ``goal_relative``: one more part, ``goal_relative``, after the encoder: the goal-relative
    estimator on the current and the goal image and the goal it gives (an untrained
    estimator, its estimate used throughout)."""
    config, station, simulator, context = _loop_station(config_path, height, width, sensor)
    set_arm_positions(station, context, np.add(config.arm.initial_positions, 0.3))
    goal = observe(station, context)
    set_arm_positions(station, context, config.arm.initial_positions)
    if net is None:
        torch.manual_seed(0)
        net = build_model(ModelConfig(height=height, width=width))
    servo = ServoConfig()
    logic = ServoLogic(servo)
    parts = (*LOOP_PARTS[:4], "goal_relative", LOOP_PARTS[4]) if goal_relative else LOOP_PARTS
    estimator = GoalRelativeGoal.throughout(untrained(height, width)) if goal_relative else None
    with compute_threads(threads):
        poses = LearnedPoses(net, servo.runtime.precision)
        transition = LearnedTransition(net)
        goal_poses = poses(goal["point_cloud"], goal["joint_angles"])
        command = station.GetInputPort("baxter.velocity_command")
        depth = station.GetOutputPort("sensor.depth_image")
        cloud = station.GetOutputPort("camera.point_cloud_image")
        joint_angles = station.GetOutputPort("baxter.position_measured")
        dt = 1.0 / servo.rate_hz
        state, times = ServoState(), {p: [] for p in parts}
        for i in range(frames + 3):
            clock = [time.perf_counter()]
            command.FixValue(context, state.command)
            simulator.AdvanceTo(context.get_time() + dt)
            clock.append(time.perf_counter())
            depth.Eval(context)
            clock.append(time.perf_counter())
            points = cloud.Eval(context)
            clock.append(time.perf_counter())
            current = poses(points, joint_angles.Eval(context))
            clock.append(time.perf_counter())
            target = goal_poses
            if estimator is not None:
                target, _ = estimator(points, goal["point_cloud"], current, goal_poses)
                clock.append(time.perf_counter())
            state = logic.step(ServoState() if state.done else state,
                               transition.residuals(current, target, logic.joints))
            clock.append(time.perf_counter())
            if i >= 3:  # the first periods build oneDNN's kernels
                for part, a, b in zip(parts, clock, clock[1:]):
                    times[part].append(1000 * (b - a))
    out = {p: statistics.median(t) for p, t in times.items()}
    periods = np.array([times[p] for p in parts])
    out["total"] = float(np.median(periods.sum(0)))
    out["sensor"] = float(np.median(periods[1:].sum(0)))
    out["real_camera"] = float(np.median(periods[2:].sum(0)))
    out["bound"] = bounding_part(out)
    return out


def bounding_part(parts: dict) -> str:
    """The part of a period (``LOOP_PARTS``, and ``goal_relative`` where measured) with the
    largest median ms."""
    return max((p for p in (*LOOP_PARTS, "goal_relative") if p in parts),
               key=lambda p: parts[p])


OWN_MOVES_PARTS = ("simulate", "render", "resize", "own_moves")


def own_moves_parts(config_path, height: int = 60, width: int = 80, sensor=(240, 320),
                    frames: int = 150, threads: int = 1) -> dict:
    """The closed loop while the finisher (``own_moves``) moves, per servo period: mean ms
    of ``simulate``, ``render`` and ``resize`` (only in the periods that read an image:
    moving and settling periods render nothing) and ``own_moves`` (its step: a sample kept,
    the next move drawn, at a round's end the read-out fitted and the goal image read),
    over ``frames`` periods of its default rounds from 1 degree off a goal; ``total`` the
    mean period (what sets the loop's rate), ``share`` the finisher's part of it, and
    ``fit`` the median ms of the periods that fitted the read-out."""
    from ..control.own_moves import OwnMovesConfig, OwnMovesLogic

    config, station, simulator, context = _loop_station(config_path, height, width, sensor)
    q0 = np.asarray(config.arm.initial_positions, float)
    set_arm_positions(station, context, q0 + np.radians(1.0))
    goal = observe(station, context)["point_cloud"][2].ravel()
    set_arm_positions(station, context, q0)
    servo = ServoConfig()
    logic = OwnMovesLogic(OwnMovesConfig(enabled=True, recover=False, max_steps=10 ** 6),
                          servo.controlled_joints, servo.u_max, servo.rate_hz)
    state = logic.start(height * width)
    command = station.GetInputPort("baxter.velocity_command")
    depth = station.GetOutputPort("sensor.depth_image")
    cloud = station.GetOutputPort("camera.point_cloud_image")
    u7 = np.zeros(len(q0))
    times = {p: [] for p in OWN_MOVES_PARTS}
    fits = []
    with compute_threads(threads):
        for _ in range(frames):
            period = dict.fromkeys(OWN_MOVES_PARTS, 0.0)
            start = time.perf_counter()
            command.FixValue(context, u7)
            simulator.AdvanceTo(context.get_time() + 1.0 / servo.rate_hz)
            period["simulate"] = 1000 * (time.perf_counter() - start)

            def images(period=period):
                a = time.perf_counter()
                depth.Eval(context)
                b = time.perf_counter()
                points = cloud.Eval(context)
                period["render"], period["resize"] = 1000 * (b - a), \
                    1000 * (time.perf_counter() - b)
                return points[2].ravel(), goal

            rounds = state.rounds
            start = time.perf_counter()
            state, u, done, _ = logic.step(state, images)
            period["own_moves"] = 1000 * (time.perf_counter() - start) - period["render"] \
                - period["resize"]
            if state.rounds != rounds:
                fits.append(period["own_moves"])
            u7[servo.controlled_joints] = u
            for p in OWN_MOVES_PARTS:
                times[p].append(period[p])
            if done:
                state = logic.start(height * width)
    out = {p: float(np.mean(t)) for p, t in times.items()}
    out["total"] = float(sum(out[p] for p in OWN_MOVES_PARTS))
    out["share"] = out["own_moves"] / out["total"]
    out["fit"] = float(np.median(fits)) if fits else float("nan")
    return out
