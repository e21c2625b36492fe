"""The push servo's planner cost, stages and refusals (sepn_drake.control.push_servo)."""

import numpy as np
import pytest
import torch

from sepn_drake.config import DIAGRAMS_DIR, load_station_config
from sepn_drake.control.push_servo import (
    HAND_CHANNEL,
    OBJECT_CHANNEL,
    PushCost,
    PushMPC,
    PushServo,
    PushServoConfig,
    _yaw_error,
)
from sepn_drake.learning.models import ModelConfig, build_model
from sepn_drake.learning.run_state import load_grown_parts
from sepn_drake.sim.station import make_station, station_plant

UP = np.array([0.0, -1.0, 0.0])  # the table's normal in a camera looking along +z


def _poses(box=(0.0, 0.0, 1.0), hand=(0.0, -0.2, 1.0)):
    poses = np.tile(np.eye(4)[:3], (OBJECT_CHANNEL + 1, 1, 1))
    poses[OBJECT_CHANNEL, :, 3] = box
    poses[HAND_CHANNEL, :, 3] = hand
    return poses


def test_yaw_error_is_about_the_normal_and_folded_to_a_quarter_turn():
    def turn(a):  # about the normal (camera -y)
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])

    R_goal = np.eye(3)
    assert abs(abs(_yaw_error(turn(0.3), R_goal, UP)) - 0.3) < 1e-9
    assert abs(_yaw_error(turn(np.pi / 2 + 0.1), R_goal, UP) - _yaw_error(turn(0.1), R_goal,
                                                                         UP)) < 1e-9


def test_pushing_the_box_toward_its_goal_costs_less_than_leaving_it():
    c = PushServoConfig()
    now = _poses()
    goal = _poses(box=(0.1, 0.0, 1.0))
    cost = PushCost(c, now, goal, np.zeros(6), UP, np.zeros(3), 0.04, "push")
    pushed, still = _poses(box=(0.05, 0.0, 1.0)), now.copy()
    for X in (pushed, still):  # the hand behind the box, on the line from the goal
        X[HAND_CHANNEL, :, 3] = X[OBJECT_CHANNEL, :, 3] - cost.offset * cost.direction
    X = np.stack([np.repeat(pushed[None], c.horizon, 0), np.repeat(still[None], c.horizon, 0)])
    U = np.zeros((2, c.horizon, 6))
    assert cost(X, U)[0] < cost(X, U)[1]
    # The contact point is behind the box, away from the goal.
    np.testing.assert_allclose(cost.direction, [1.0, 0.0, 0.0], atol=1e-12)


def test_the_approach_target_is_above_the_contact_point():
    c = PushServoConfig()
    now, goal = _poses(), _poses(box=(0.1, 0.0, 1.0))
    approach = PushCost(c, now, goal, np.zeros(6), UP, np.zeros(3), 0.04, "approach")
    push = PushCost(c, now, goal, np.zeros(6), UP, np.zeros(3), 0.04, "push")
    X = now[None, None]
    lift = approach.targets(X) - push.targets(X)
    assert lift[0, 0] @ UP > 0.05  # over the top first


def _net(parts: int, kind: str = "sepn"):
    return build_model(ModelConfig(kind=kind, num_parts=parts)).eval()


def test_the_push_servo_refuses_an_arm_model_and_an_arm_only_station():
    config = load_station_config(DIAGRAMS_DIR / "push.yaml")
    plant = station_plant(make_station(config))
    checkpoint = {"data": {"dt": 1 / 15}}
    with pytest.raises(ValueError, match="num_parts 9"):
        PushServo(_net(8), checkpoint, config, plant)
    arm_only = load_station_config(DIAGRAMS_DIR / "sim.yaml")
    with pytest.raises(ValueError, match="no object"):
        PushServo(_net(9), checkpoint, arm_only, plant)
    servo = PushServo(_net(9), checkpoint, config, plant, precision="fp32")
    assert {servo.get_input_port(i).get_name() for i in range(servo.num_input_ports())} \
        == {"point_cloud", "goal_point_cloud"}
    assert servo.HasOutputPort("velocity_command") and servo.HasOutputPort("done")
    assert isinstance(servo.GetSubsystemByName("push_mpc"), PushMPC)


def test_a_grown_model_keeps_the_arm_parts_weights():
    small, big = _net(8), _net(9)
    torch.manual_seed(1)
    before = {k: v.clone() for k, v in big.state_dict().items()}
    load_grown_parts(big, small.state_dict())
    for name, value in small.state_dict().items():
        grown = big.state_dict()[name]
        lead = grown[tuple(slice(0, n) for n in value.shape)]
        assert torch.equal(lead, value), name
        if grown.shape != value.shape:  # the new part's entries keep their initialisation
            rest = grown.clone()
            rest[tuple(slice(0, n) for n in value.shape)] = 0
            kept = before[name].clone()
            kept[tuple(slice(0, n) for n in value.shape)] = 0
            assert torch.equal(rest, kept), name
