"""PoseMPC: its planners on a toy transition, its limits, smoothness and keep-out boxes, its
settings' errors, its system in a fresh diagram (its runs: tests/experiments/test_mpc_runs.py)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from sepn_drake.control.controller import PoseMPC
from sepn_drake.control.monitor import MonitorConfig
from sepn_drake.control.mpc import PlanCost, Rollouts, box_depth, limit_controls
from sepn_drake.control.servo_config import MPCConfig, ServoConfig
from sepn_drake.control.servo_logic import MPCLogic, PoseProblem, ServoLogic, ServoState
from sepn_drake.task_set import load_tasks

DT = 1.0 / 30.0


class PointTransition:
    """A toy transition: one pose, identity rotation, whose origin moves by the first three
    controls x dt (m/s), exactly. What the planner sees is what happens."""

    num_poses = 1
    horizon = 1.0

    def rollout(self, poses, controls, periods=1.0):
        out = np.array(np.broadcast_to(poses, (len(controls), 1, 3, 4)), float)
        out[:, 0, :, 3] += periods * DT * np.asarray(controls, float)[:, :3]
        return out

    def residuals(self, poses, goal_poses, joints):
        def r(U):
            full = np.zeros((len(U), 7))
            full[:, joints] = U
            moved = self.rollout(np.broadcast_to(poses, (len(U), *np.shape(poses))), full)
            return (moved - goal_poses).reshape(len(U), -1)

        return r


def _pose(p):
    P = np.zeros((1, 3, 4))
    P[0, :, :3] = np.eye(3)
    P[0, :, 3] = p
    return P


def _servo(config, start, goal, steps=150):
    """Servos the toy with ``config``'s method; returns the final state, the commands and
    the origin's path (the true poses: the toy's prediction is exact)."""
    transition = PointTransition()
    logic = MPCLogic(config, transition) if config.method == "mpc" else ServoLogic(config)
    P, G = _pose(start), _pose(goal)
    state, commands, path = ServoState(), [], [P[0, :, 3]]
    for _ in range(steps):
        r = transition.residuals(P, G, logic.joints)
        state = logic.step(state, PoseProblem(r, P, G))
        if state.done:
            break
        commands.append(state.command[:3])
        P = transition.rollout(P[None], state.command[None])[0]
        path.append(P[0, :, 3])
    return state, np.asarray(commands), np.asarray(path)


def _config(keepout_boxes=(), u_max=1.0, **mpc):
    """PoseMPC on the toy's three joints, the monitor off; ``mpc``: MPCConfig settings."""
    return ServoConfig(method="mpc", controlled_joints=[0, 1, 2], u_max=u_max,
                       monitor=MonitorConfig(window=0), keepout_boxes=list(keepout_boxes),
                       mpc=MPCConfig(**{"horizon": 15, "samples": 32, **mpc}))


START, GOAL = [0.0, 0.0, 1.0], [0.3, 0.1, 1.0]


@pytest.mark.parametrize("planner", ["mppi", "ilqr"])
def test_planner_reaches_the_goal_of_a_toy(planner):
    state, commands, path = _servo(_config(planner=planner), START, GOAL)
    assert state.reason == "converged" and not state.failed
    assert np.linalg.norm(path[-1] - GOAL) < 1e-2 * np.linalg.norm(np.subtract(GOAL, START))
    assert state.plan.shape == (15, 3)


@pytest.mark.parametrize("mode", ["joint", "norm"])
def test_commands_respect_the_velocity_limit(mode):
    config = _config(u_max=0.5, velocity_limit=mode)
    _, commands, _ = _servo(config, START, [1.0, -0.8, 1.5], steps=40)
    size = np.abs(commands).max(1) if mode == "joint" else np.linalg.norm(commands, axis=1)
    assert size.max() <= 0.5 + 1e-9
    assert size.max() > 0.4  # the goal is far: the planner goes at (near) the limit
    np.testing.assert_allclose(limit_controls([[2.0, -1.0]], 1.0, "joint"), [[1.0, -0.5]])


@pytest.mark.parametrize("planner", ["mppi", "ilqr"])
def test_commands_change_smoothly(planner):
    config = _config(planner=planner, max_accel=6.0)
    _, commands, _ = _servo(config, START, GOAL, steps=40)
    changes = np.abs(np.diff(commands, axis=0, prepend=0.0))  # from rest
    assert changes.max() <= 6.0 * DT + 1e-9


def test_smoothness_weight_smooths_ilqrs_commands():
    def largest_change(weight):  # from rest: the arm starts still
        config = _config(planner="ilqr", smoothness=weight, max_accel=1e3)
        _, commands, _ = _servo(config, START, GOAL, steps=40)
        return np.abs(np.diff(commands, axis=0, prepend=0.0)).max()

    assert largest_change(5.0) < 0.6 * largest_change(0.0)


def test_mpc_keeps_out_of_a_box_that_gauss_newton_crosses():
    # A cube half way along the straight line from start to goal.
    box = [0.13, 0.02, 0.97, 0.17, 0.08, 1.03]
    gn_config = ServoConfig(controlled_joints=[0, 1, 2], monitor=MonitorConfig(window=0))
    _, _, gn_path = _servo(gn_config, START, GOAL)
    assert (box_depth(gn_path, np.asarray([box])) > 0).any()  # the box is in GN's way
    state, _, path = _servo(_config(keepout_boxes=[box]), START, GOAL)
    assert state.reason == "converged"
    assert (box_depth(path, np.asarray([box])) < 0).all()


@pytest.mark.parametrize("metric", [False, True])
def test_plan_cost_gradient_matches_finite_differences(metric):
    # One period a planned step: the derivatives leave out the periods in between.
    config = _config(keepout_boxes=[[0.0, 0.0, 0.9, 0.2, 0.2, 1.1]], step=1)
    goal = _pose(GOAL)
    M = np.random.default_rng(0).normal(size=(3, 12)) if metric else None
    cost = PlanCost(config, goal, np.zeros(3), _pose(START), M)
    x = _pose([0.05, 0.16, 1.0]).reshape(-1)  # inside the box, near a face
    g, _ = cost.state_derivatives(x, 3)

    def c(x):  # step 3's pose terms alone: the others do not depend on x
        X = np.broadcast_to(goal, (1, config.mpc.horizon, 1, 3, 4)).copy()
        X[0, 3] = x.reshape(1, 3, 4)
        return cost(X, np.zeros((1, config.mpc.horizon, 3)))[0]

    numeric = np.array([(c(x + 1e-6 * e) - c(x - 1e-6 * e)) / 2e-6 for e in np.eye(x.size)])
    np.testing.assert_allclose(g, numeric, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("setting, value, message", [
    ("planner", "cem", "mpc.planner 'cem' is not 'mppi' or 'ilqr'"),
    ("horizon", 0, r"mpc.horizon \(0\) must be >= 1"),
    ("samples", 2, r"mpc.samples \(2\) must be >= 4"),
    ("noise", 0.0, r"mpc.noise \(0.0\) must be > 0"),
    ("max_accel", -1.0, r"mpc.max_accel \(-1.0\) must be > 0"),
    ("smoothness", -1.0, r"mpc.smoothness \(-1.0\) must be >= 0"),
    ("velocity_limit", "box", "mpc.velocity_limit 'box' is not 'joint' or 'norm'"),
    ("cost", "pos", "mpc.cost 'pos' is not 'joint', 'pose' or 'auto'"),
    ("keepout_margin", 0.0, r"mpc.keepout_margin \(0.0\) must be > 0"),
])
def test_settings_are_checked_by_name(setting, value, message):
    with pytest.raises(ValueError, match=message):
        ServoConfig(method="mpc", mpc=MPCConfig(**{setting: value})).validate()


@pytest.mark.parametrize("setting, value, message", [
    ("keepout_boxes", [[0, 0, 0, 1, 1]], r"keepout_boxes\[0\] .* must be \[x_min"),
    ("keepout_boxes", [[0, 0, 0, -1, 1, 1]], r"keepout_boxes\[0\] .* each min below"),
    ("method", "ilqr", "servo method 'ilqr' is not one of"),
])
def test_servo_settings_are_checked_by_name(setting, value, message):
    with pytest.raises(ValueError, match=message):
        ServoConfig(**{"method": "mpc", setting: value}).validate()


def test_pose_mpc_has_the_controllers_ports_in_a_fresh_diagram():
    builder = DiagramBuilder()
    config = _config()
    controller = builder.AddSystem(PoseMPC(PointTransition(), config))
    for port, p in (("poses", START), ("goal_poses", GOAL)):
        source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(_pose(p))))
        builder.Connect(source.get_output_port(), controller.GetInputPort(port))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.05)
    ctx = controller.GetMyContextFromRoot(simulator.get_context())
    assert [controller.get_input_port(i).get_name()
            for i in range(controller.num_input_ports())] == ["poses", "goal_poses"]
    assert [controller.get_output_port(i).get_name()
            for i in range(controller.num_output_ports())] == \
        ["joint_velocities", "error", "done", "failed"]
    u = controller.GetOutputPort("joint_velocities").Eval(ctx)
    assert np.all(np.abs(u) <= 1.0 + 1e-12) and np.linalg.norm(u) > 0 and u[3:].sum() == 0
    assert controller.state(ctx).iterations == 2
    with pytest.raises(TypeError, match="rollout"):
        PoseMPC(object(), config)


def test_rollouts_are_the_kinematic_transitions_steps(station):
    from sepn_drake.control.servo_models import KinematicTransition
    from sepn_drake.sim.station import set_arm_positions, station_plant

    transition = KinematicTransition(station_plant(station), DT)
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, load_tasks()[0].start)
    P = station.GetOutputPort("baxter.link_poses_in_camera").Eval(context)[:, :3]
    U = np.random.default_rng(0).uniform(-1, 1, (3, 4, 7))
    X = Rollouts(transition, range(7)).trajectories(P, U)
    x = P
    for t in range(4):  # one rollout, step by step, one pose set at a time
        x = transition.rollout(x, U[1, t][None])[0]
    np.testing.assert_allclose(X[1, -1], x, atol=1e-12)
