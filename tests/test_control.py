"""The servo: its step math, its stop rules, bad observations, and composing it anywhere."""

import numpy as np
import pytest
import torch
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from sepn_drake.control.controller import (
    PoseSpaceServo,
    ServoConfig,
    ServoLogic,
    ServoState,
    backprop_step,
    error_of,
    finite_difference_jacobian,
    gauss_newton_step,
)


class LinearModel:
    """r(u) = r0 + A^T u: a known linear transition model in a 'pose space' of size m."""

    inputs = ("point_cloud",)

    def __init__(self, n=6, m=24, seed=0):
        rng = np.random.default_rng(seed)
        self.A = rng.normal(size=(n, m))
        self.r0 = rng.normal(size=m)

    def residuals(self, observation, target, joints):
        return lambda U: self.r0 + np.asarray(U) @ self.A


def test_gauss_newton_step_is_the_damped_least_squares_solution():
    model = LinearModel()
    r0, J = finite_difference_jacobian(model.residuals({}, None, None), 6, 1e-3)
    np.testing.assert_allclose(J, model.A, atol=1e-8)
    step = gauss_newton_step(r0, J, damping=1e-4)
    # Damped least squares: minimise ||r0 + A^T u||^2 + lambda ||u||^2.
    stacked = np.vstack([model.A.T, np.sqrt(1e-4) * np.eye(6)])
    expected = np.linalg.lstsq(stacked, np.concatenate([-model.r0, np.zeros(6)]), rcond=None)[0]
    np.testing.assert_allclose(step, expected, rtol=1e-8, atol=1e-10)


def test_backprop_step_is_the_error_gradient():
    model = LinearModel()
    r0, J = finite_difference_jacobian(model.residuals({}, None, None), 6, 1e-3)
    u = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    r = torch.as_tensor(model.r0) + u @ torch.as_tensor(model.A)
    error = 1000.0 * 0.5 * (r**2).mean()
    error.backward()
    np.testing.assert_allclose(backprop_step(r0, J, 1000.0), -u.grad.numpy(), rtol=1e-6)
    assert error_of(r0, 1000.0) == pytest.approx(error.item())


def test_finite_difference_jacobian_matches_autograd_on_the_transition_net():
    from sepn_drake.learning.models import PoseTransition
    from sepn_drake.sim import se3_torch

    torch.manual_seed(0)
    net = PoseTransition(num_parts=8, num_joints=7)  # runs in float32, like the servo
    last = [m for m in net.modules() if isinstance(m, torch.nn.Linear)][-1]
    last.weight.data.normal_(0, 0.1)  # a transition that is not near identity
    poses = se3_torch.pose_to_matrix(0.3 * torch.randn(1, 8, 6, dtype=torch.float32))
    target = se3_torch.pose_to_matrix(0.3 * torch.randn(1, 8, 6, dtype=torch.float32))

    def residual(u):  # u (B, 7) -> (B, 96): poses after one step minus the goal
        deltas = net(poses.expand(len(u), -1, -1, -1), u)
        return (se3_torch.compose(deltas, poses.expand(len(u), -1, -1, -1)) - target).flatten(1)

    with torch.no_grad():
        r0, J = finite_difference_jacobian(
            lambda U: residual(torch.as_tensor(U, dtype=torch.float32)).numpy(), 7, 1e-3)
    exact = torch.autograd.functional.jacobian(lambda u: residual(u[None])[0],
                                               torch.zeros(7, dtype=torch.float32))
    # float32 residuals differenced over eps = 1e-3: agreement to ~1% of the largest entry.
    np.testing.assert_allclose(J, exact.numpy().T, atol=1e-2 * np.abs(exact.numpy()).max())


def _run(logic, residual_fn, steps=300):
    state = ServoState(target=np.zeros(1))
    for _ in range(steps):
        state = logic.step(state, residual_fn)
        if state.done:
            break
    return state


def test_linear_servo_converges_and_never_at_step_zero():
    # A plant that integrates the command: r_{k+1} = r_k + A^T u_k dt.
    model = LinearModel(n=6, m=12)
    logic = ServoLogic(ServoConfig())
    r = model.A.T @ np.random.default_rng(1).normal(size=6)  # a goal the controls can reach
    state = ServoState(target=np.zeros(1))
    for _ in range(300):
        state = logic.step(state, lambda U, r=r: r + np.asarray(U) @ model.A / 30.0)
        if state.done:
            break
        r = r + state.command[:6] @ model.A / 30.0
    assert state.reason == "converged" and not state.failed
    assert len(state.errors) > 1 and state.errors[-1] < ServoConfig().stop_below * state.errors[0]


def _servo_linear_plant(A_model, A_world, max_rises=10, steps=300):
    """The servo steering with A_model while the observations move by A_world."""
    logic = ServoLogic(ServoConfig(max_rises=max_rises))
    r = A_model.T @ np.random.default_rng(1).normal(size=len(A_model))
    state = ServoState(target=np.zeros(1))
    for _ in range(steps):
        state = logic.step(state, lambda U, r=r: r + np.asarray(U) @ A_model / 30.0)
        if state.done:
            break
        r = r + state.command[:6] @ A_world / 30.0
    return state


def test_model_monitor_stays_quiet_while_the_model_predicts_what_it_sees():
    A = LinearModel(n=6, m=12).A
    state = _servo_linear_plant(A, A)
    assert state.reason == "converged" and not state.failed
    missed = np.array(state.surprise)[:, 0]
    assert len(missed) > 10 and np.all(missed < 1e-9)  # a linear model predicts exactly


def test_model_monitor_fails_a_servo_whose_model_is_wrong():
    """The observations move against the prediction (a corrupted encoder): with the error
    rule switched off, the monitor alone stops it, after one window of steps."""
    A = LinearModel(n=6, m=12).A
    state = _servo_linear_plant(A, -A, max_rises=1000)
    assert state.failed and "model monitor" in state.reason
    assert len(state.errors) == ServoConfig().monitor_window + 1


def test_model_monitor_fails_a_servo_whose_sensor_froze():
    """A frozen sensor: the servo commands motion and nothing it observes moves."""
    simulator, servo, ctx = _fresh_diagram(np.ones((3, 8, 10), np.float32), LinearModel())
    simulator.AdvanceTo(1.0)
    state = servo.state(ctx)
    assert state.failed and "model monitor" in state.reason
    assert servo.GetOutputPort("failed").Eval(ctx)[0] == 1.0
    assert np.all(servo.GetOutputPort("joint_velocities").Eval(ctx) == 0.0)


def test_collapsed_pose_space_fails_instead_of_converging():
    """A collapsed pose space puts start and goal at the same poses: e0 ~ 0. A loose
    absolute threshold would call that convergence at step 0; the servo must fail."""
    logic = ServoLogic(ServoConfig())
    state = _run(logic, lambda U: np.full((len(U), 24), 1e-9))
    assert state.done and state.failed and len(state.errors) == 1
    assert "does not distinguish" in state.reason


def test_rising_error_stops_the_servo():
    calls = {"n": 0}

    def worsening(U):
        calls["n"] += 1
        return np.full((len(U), 4), 1.0 + 0.1 * calls["n"]) + np.asarray(U)[:, :1]

    state = _run(ServoLogic(ServoConfig()), worsening)
    assert state.failed and "rose" in state.reason and len(state.errors) == 11


def _fresh_diagram(cloud, model):
    """The servo in a diagram the station builder did not make: constant sources."""
    builder = DiagramBuilder()
    servo = builder.AddSystem(PoseSpaceServo(model, ServoConfig(), image_shape=cloud.shape[1:]))
    cloud_source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(cloud)))
    q_source = builder.AddSystem(ConstantVectorSource(np.zeros(7)))
    pose_source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform())))
    builder.Connect(cloud_source.get_output_port(), servo.GetInputPort("point_cloud"))
    builder.Connect(q_source.get_output_port(), servo.GetInputPort("joint_angles"))
    builder.Connect(pose_source.get_output_port(), servo.GetInputPort("camera_pose"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    servo_context = servo.GetMyMutableContextFromRoot(context)
    servo.set_target(servo_context, np.zeros(24))
    return simulator, servo, servo_context


def test_servo_composes_into_a_fresh_diagram():
    cloud = np.ones((3, 8, 10), np.float32)
    simulator, servo, ctx = _fresh_diagram(cloud, LinearModel())
    simulator.AdvanceTo(0.19)
    u = servo.GetOutputPort("joint_velocities").Eval(ctx)
    assert np.all(np.isfinite(u)) and 0 < np.linalg.norm(u) <= 1.0 + 1e-9
    assert u[6] == 0.0  # w2 is not controlled without joint angles
    assert len(servo.state(ctx).errors) == 6  # steps at 0, 1/30, ..., 5/30 s; in the Context
    assert servo.GetOutputPort("done").Eval(ctx)[0] == 0.0


@pytest.mark.parametrize("bad", ["nan", "empty"])
def test_bad_depth_frame_holds_zero_velocity_and_raises_the_flag(bad):
    cloud = np.ones((3, 8, 10), np.float32)
    if bad == "nan":
        cloud[0, 2, 3] = np.nan
    else:
        cloud[:] = 0.0
    simulator, servo, ctx = _fresh_diagram(cloud, LinearModel())
    simulator.AdvanceTo(0.1)
    assert np.all(servo.GetOutputPort("joint_velocities").Eval(ctx) == 0.0)
    assert servo.GetOutputPort("failed").Eval(ctx)[0] == 1.0
    assert "bad observation" in servo.state(ctx).reason


def test_learned_and_point_space_models_give_residuals_and_gradients(station, sim_config):
    """Untrained nets through the servo-model adapters: shapes, and autograd = FD."""
    from sepn_drake.control.closed_loop import observe
    from sepn_drake.control.servo_models import LearnedPoseModel, PointSpaceModel
    from sepn_drake.learning.models import ModelConfig, build_model
    from sepn_drake.sim.station import set_arm_positions

    torch.manual_seed(0)
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, sim_config.arm.initial_positions)
    start = observe(station, context)
    set_arm_positions(station, context, np.add(sim_config.arm.initial_positions, 0.2))
    goal = observe(station, context)
    joints = np.arange(6)
    for kind, adapter in (("sepn", LearnedPoseModel), ("sepn_ja", LearnedPoseModel),
                          ("se3net", PointSpaceModel), ("flow_ja", PointSpaceModel)):
        net = build_model(ModelConfig(kind=kind, height=60, width=80))
        for p in net.parameters():  # make the control matter in an untrained net
            p.data.add_(0.05 * torch.randn_like(p))
        model = adapter(net)
        r = model.residuals(start, model.target_from(goal), joints)
        r0, J = finite_difference_jacobian(r, 6, 1e-2)
        assert np.all(np.isfinite(J)) and np.abs(J).max() > 0, kind
        r0_autograd, grad = r.gradient(1000.0)
        np.testing.assert_allclose(r0_autograd, r0, rtol=1e-4, atol=1e-6)
        fd_grad = -backprop_step(r0, J, 1000.0)
        cosine = grad @ fd_grad / (np.linalg.norm(grad) * np.linalg.norm(fd_grad))
        assert cosine > 0.9, (kind, cosine)


@pytest.mark.parametrize("name", ["sepn_cpu_60x80.pt", "sepn_kp_noisy_cpu_60x80.pt"])
def test_bf16_servo_matches_fp32_on_the_shipped_model(station, sim_config, name):
    """Control runs the encoder in bf16 where the CPU has bf16 units ("auto"): on the
    shipped depth-only models (both pose heads) its poses and Gauss-Newton steps must
    match fp32's."""
    from sepn_drake.config import MODELS_DIR
    from sepn_drake.control.closed_loop import observe
    from sepn_drake.control.servo_models import LearnedPoseModel
    from sepn_drake.learning.training import load_model
    from sepn_drake.sim.station import set_arm_positions

    context = station.CreateDefaultContext()
    observations = []
    for offset in (0.0, 0.15, -0.15):
        set_arm_positions(station, context, np.add(sim_config.arm.initial_positions, offset))
        observations.append(observe(station, context))
    path = MODELS_DIR / "checkpoints" / name
    fp32 = LearnedPoseModel(load_model(path)[0], "fp32")
    bf16 = LearnedPoseModel(load_model(path)[0], "bf16")
    joints = np.arange(6)
    for obs, goal in ((observations[0], observations[1]), (observations[2], observations[0])):
        p32, p16 = fp32.poses(obs), bf16.poses(obs)
        spread = (fp32.poses(goal) - p32).abs().max()
        assert (p16 - p32).abs().max() < 0.1 * spread
        target = fp32.target_from(goal)
        steps = []
        for model in (fp32, bf16):
            r0, J = finite_difference_jacobian(model.residuals(obs, target, joints), 6, 1e-3)
            steps.append(gauss_newton_step(r0, J, 1e-4))
        cosine = steps[0] @ steps[1] / np.linalg.norm(steps[0]) / np.linalg.norm(steps[1])
        assert cosine > 0.95, cosine
