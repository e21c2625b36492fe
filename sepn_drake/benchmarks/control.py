"""Controller speed: one servo step (encode + finite-difference Jacobian + solve)."""

import time

import numpy as np
import torch

from ..config import load_station_config
from ..control import ServoConfig, ServoLogic, ServoState
from ..models import ModelConfig, build_model
from ..servo_models import LearnedPoseModel, PointSpaceModel
from ..servoing import observe
from ..station import make_station, set_arm_positions


def _observations(config_path, height, width):
    config = load_station_config(config_path)
    config.camera.height, config.camera.width = height, width
    station = make_station(config)
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, config.arm.initial_positions)
    start = observe(station, context)
    set_arm_positions(station, context, np.add(config.arm.initial_positions, 0.3))
    return start, observe(station, context)


def control_hz(config_path, kind: str, channels: str, height: int, width: int,
               precision: str = "fp32", steps: int = 50) -> float:
    """Servo steps per second for an (untrained: speed does not depend on the weights)
    model of ``kind``; ``precision`` "fp32" or "bf16" (autocast + channels-last)."""
    start, goal = _observations(config_path, height, width)
    net = build_model(ModelConfig(kind=kind, channels=channels, height=height, width=width))
    model = (LearnedPoseModel if kind.startswith("sepn") else PointSpaceModel)(net, precision)
    logic = ServoLogic(ServoConfig(method="gn"))
    with torch.no_grad():
        target = model.target_from(goal)
        state = ServoState(target=target)
        for i in range(steps + 3):
            if i == 3:
                t0 = time.perf_counter()
            state = logic.step(ServoState(target=target, errors=[1e9]) if state.done else state,
                               model.residuals(start, target, logic.joints))
    return steps / (time.perf_counter() - t0)
