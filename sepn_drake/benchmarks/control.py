"""Controller speed: one servo step (encode + finite-difference Jacobian + solve; for
method "mpc", encode + PoseMPC's warm-started plan).

``control_rates`` measures several models / precisions / runtimes interleaved in one
process (rounds of steps, each variant in turn), so that their ratios hold on a machine
whose speed drifts; ``control_hz`` is one variant alone.
"""

import statistics
import time

import numpy as np
import torch

from ..config import load_station_config
from ..control.runtimes import compute_threads
from ..control.servo_config import ServoConfig
from ..control.servo_logic import MPCLogic, PoseProblem, ServoLogic, ServoState
from ..control.servo_models import (
    GoalRelativeGoal,
    LearnedPoses,
    LearnedTransition,
    PointSpaceModel,
)
from ..experiments.closed_loop import observe
from ..learning.goal_relative import untrained
from ..learning.models import ModelConfig, build_model
from ..sim.station import make_station, set_arm_positions


def _observations(config_path, height, width):
    config = load_station_config(config_path)
    config.camera.height, config.camera.width = height, width
    station = make_station(config)
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, config.arm.initial_positions)
    start = observe(station, context)
    set_arm_positions(station, context, np.add(config.arm.initial_positions, 0.3))
    return start, observe(station, context)


def station_clouds(config_path, height: int, width: int, count: int, seed: int = 0):
    """``count`` point clouds (count, 3, H, W) the station renders with the arm at random
    positions (uniform within +-0.5 rad of its initial ones, in its limits): real depth
    images for calibrating "openvino_int8" where no recorded data is at hand."""
    config = load_station_config(config_path)
    config.camera.height, config.camera.width = height, width
    station = make_station(config)
    context = station.CreateDefaultContext()
    plant = station.GetSubsystemByName("plant")
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q0 = np.asarray(config.arm.initial_positions, float)
    rng = np.random.default_rng(seed)
    clouds = []
    for _ in range(count):
        q = np.clip(q0 + rng.uniform(-0.5, 0.5, len(q0)), lower, upper)
        set_arm_positions(station, context, q)
        clouds.append(observe(station, context)["point_cloud"])
    return np.stack(clouds).astype(np.float32)


def _stepper(observations, kind, channels, height, width, precision, runtime,
             method="gn"):
    """One servo step at a time for an (untrained: speed does not depend on the weights)
    model, what a controller's update runs; restarts the servo state when it stops.
    ``method`` "mpc": PoseMPC's step (SE3-Pose-Nets only), its plan warm-started;
    "goal_relative": Gauss-Newton to the goal-relative estimator's goal (an untrained
    estimator, run every step on the current and the goal image, as the encoder runs it)."""
    start, goal = observations
    torch.manual_seed(0)
    net = build_model(ModelConfig(kind=kind, channels=channels, height=height, width=width))
    goal_relative = None
    if method == "goal_relative":
        method = "gn"
        goal_relative = GoalRelativeGoal.throughout(untrained(height, width))
    config = ServoConfig(method=method)
    logic = ServoLogic(config)
    if kind.startswith("sepn"):
        calibration = None  # the speed of int8 does not depend on its ranges either
        if runtime == "openvino_int8":
            calibration = np.stack([start["point_cloud"], goal["point_cloud"]])
        poses = LearnedPoses(net, precision, runtime=runtime, calibration=calibration)
        transition = LearnedTransition(net)
        goal_poses = poses(goal["point_cloud"], goal["joint_angles"])
        if method == "mpc":
            logic = MPCLogic(config, transition)

        def residuals():
            current = poses(start["point_cloud"], start["joint_angles"])
            target = goal_poses
            if goal_relative is not None:
                target, _ = goal_relative(start["point_cloud"], goal["point_cloud"], current,
                                          goal_poses)
            r = transition.residuals(current, target, logic.joints)
            return PoseProblem(r, current, goal_poses) if method == "mpc" else r
    elif runtime == "eager" and method != "mpc":
        model = PointSpaceModel(net, precision)

        def residuals():
            return model.residuals(start["point_cloud"], start["part_image"],
                                   start["link_poses"], goal["link_poses"],
                                   start["joint_angles"], logic.joints)
    else:
        raise ValueError("runtimes other than eager, and method mpc, are for SE3-Pose-Nets "
                         "only")
    state = [ServoState()]

    @torch.no_grad()
    def step():
        s = ServoState() if state[0].done else state[0]
        state[0] = logic.step(s, residuals())

    return step


def control_rates(config_path, variants: dict, height: int, width: int, steps: int = 50,
                  rounds: int = 5, threads: int = 1) -> dict:
    """Servo steps per second of each variant, name -> (kind, channels, precision,
    runtime[, method]), measured interleaved: ``rounds`` rounds of ``steps`` steps of every variant
    in turn, the median round per variant. ``threads``: torch's (and the runtimes') thread
    count, the servo's own default (``ServoConfig.runtime.threads``, 1)."""
    with compute_threads(threads):
        observations = _observations(config_path, height, width)
        steppers = {name: _stepper(observations, kind, channels, height, width, *rest)
                    for name, (kind, channels, *rest) in variants.items()}
        for step in steppers.values():
            for _ in range(3):
                step()
        seconds = {name: [] for name in steppers}
        for _ in range(rounds):
            for name, step in steppers.items():
                t0 = time.perf_counter()
                for _ in range(steps):
                    step()
                seconds[name].append((time.perf_counter() - t0) / steps)
    return {name: 1.0 / statistics.median(s) for name, s in seconds.items()}


def control_hz(config_path, kind: str, channels: str, height: int, width: int,
               precision: str = "fp32", steps: int = 50, runtime: str = "eager",
               threads: int = 1) -> float:
    """Servo steps per second for one model of ``kind``; ``precision`` "fp32" or "bf16"
    (autocast + channels-last); ``runtime`` the pose path's (``sepn_drake.control.runtimes``;
    SE3-Pose-Nets only)."""
    return control_rates(config_path, {"x": (kind, channels, precision, runtime)}, height,
                         width, steps, 1, threads)["x"]
