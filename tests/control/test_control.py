"""The servo: its step math, its stop rules, bad observations, and its systems composed
anywhere."""

import numpy as np
import pytest
import torch
from keypoint_nets import keypoint_net
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from sepn_drake.config import MODELS_DIR
from sepn_drake.control.controller import PoseController
from sepn_drake.control.encoder import PoseEncoder
from sepn_drake.control.servo_config import ServoConfig, StopConfig
from sepn_drake.control.servo_logic import ServoLogic, ServoState
from sepn_drake.control.servo_models import (
    JitteredPoses,
    KinematicTransition,
    LearnedPoses,
    LearnedTransition,
    PointSpaceModel,
)
from sepn_drake.control.steps import (
    backprop_step,
    error_of,
    finite_difference_jacobian,
    gauss_newton_step,
)
from sepn_drake.experiments.closed_loop import observe
from sepn_drake.learning.checkpoints import load_model
from sepn_drake.learning.models import ModelConfig, build_model
from sepn_drake.sim.station import set_arm_positions


class LinearModel:
    """r(u) = r0 + A^T u: a known linear transition in a 'pose space' of size m, whatever
    the poses (K of them, for the controller's ports)."""

    def __init__(self, n=6, m=24, seed=0, num_poses=2):
        self.num_poses = num_poses
        rng = np.random.default_rng(seed)
        self.A = rng.normal(size=(n, m))
        self.r0 = rng.normal(size=m)

    def residuals(self, poses, goal_poses, joints):
        return lambda U: self.r0 + np.asarray(U) @ self.A


def test_gauss_newton_step_is_the_damped_least_squares_solution():
    model = LinearModel()
    r0, J = finite_difference_jacobian(model.residuals(None, None, None), 6, 1e-3)
    np.testing.assert_allclose(J, model.A, atol=1e-8)
    step = gauss_newton_step(r0, J, damping=1e-4)
    # Damped least squares: minimise ||r0 + A^T u||^2 + lambda ||u||^2.
    stacked = np.vstack([model.A.T, np.sqrt(1e-4) * np.eye(6)])
    expected = np.linalg.lstsq(stacked, np.concatenate([-model.r0, np.zeros(6)]), rcond=None)[0]
    np.testing.assert_allclose(step, expected, rtol=1e-8, atol=1e-10)


def test_backprop_step_is_the_error_gradient():
    model = LinearModel()
    r0, J = finite_difference_jacobian(model.residuals(None, None, None), 6, 1e-3)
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
    state = ServoState()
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
    state = ServoState()
    for _ in range(300):
        state = logic.step(state, lambda U, r=r: r + np.asarray(U) @ model.A / 30.0)
        if state.done:
            break
        r = r + state.command[:6] @ model.A / 30.0
    assert state.reason == "converged" and not state.failed
    assert state.iterations > 1 and state.error < ServoConfig().stop.below * state.first_error


def _servo_linear_plant(A_model, A_world, max_rises=10, steps=300):
    """The servo steering with A_model while the observations move by A_world; returns
    the last state and every model-monitor record."""
    logic = ServoLogic(ServoConfig(stop=StopConfig(max_rises=max_rises)))
    r = A_model.T @ np.random.default_rng(1).normal(size=len(A_model))
    state, surprise = ServoState(), []
    for _ in range(steps):
        state = logic.step(state, lambda U, r=r: r + np.asarray(U) @ A_model / 30.0)
        if state.surprise_count > len(surprise):
            surprise.append(state.surprise)
        if state.done:
            break
        r = r + state.command[:6] @ A_world / 30.0
    return state, surprise


def test_servo_state_keeps_a_fixed_size():
    """The state Drake copies every step holds no history: the monitor keeps one window."""
    A = LinearModel(n=6, m=12).A
    state, surprise = _servo_linear_plant(A, A)
    assert len(surprise) > ServoConfig().monitor.window
    assert state.recent_surprise == tuple(surprise[-ServoConfig().monitor.window:])
    assert not any(isinstance(v, list) for v in vars(state).values())


def test_model_monitor_stays_quiet_while_the_model_predicts_what_it_sees():
    A = LinearModel(n=6, m=12).A
    state, surprise = _servo_linear_plant(A, A)
    assert state.reason == "converged" and not state.failed
    missed = np.array(surprise)[:, 0]
    assert len(missed) > 10 and np.all(missed < 1e-9)  # a linear model predicts exactly


def test_model_monitor_fails_a_servo_whose_model_is_wrong():
    """The observations move against the prediction (a corrupted encoder): with the error
    rule switched off, the monitor alone stops it, after one window of steps."""
    A = LinearModel(n=6, m=12).A
    state, _ = _servo_linear_plant(A, -A, max_rises=1000)
    assert state.failed and "model monitor" in state.reason
    assert state.iterations == ServoConfig().monitor.window + 1


def test_model_monitor_fails_a_servo_whose_sensor_froze():
    """A frozen sensor: the servo commands motion and nothing it observes moves."""
    simulator, servo, ctx = _fresh_diagram(LinearModel())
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
    assert state.done and state.failed and state.iterations == 1
    assert "does not distinguish" in state.reason


def test_rising_error_stops_the_servo():
    calls = {"n": 0}

    def worsening(U):
        calls["n"] += 1
        return np.full((len(U), 4), 1.0 + 0.1 * calls["n"]) + np.asarray(U)[:, :1]

    state = _run(ServoLogic(ServoConfig()), worsening)
    assert state.failed and "rose" in state.reason and state.iterations == 11


def _fresh_diagram(transition, poses=None):
    """The controller in a diagram the station builder did not make: constant current and
    goal poses (a sensor that froze)."""
    if poses is None:
        poses = np.zeros((transition.num_poses, 3, 4))
    builder = DiagramBuilder()
    controller = builder.AddSystem(PoseController(transition, ServoConfig()))
    for port in ("poses", "goal_poses"):
        source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(poses)))
        builder.Connect(source.get_output_port(), controller.GetInputPort(port))
    simulator = Simulator(builder.Build())
    return simulator, controller, controller.GetMyContextFromRoot(simulator.get_context())


def test_controller_composes_into_a_fresh_diagram():
    simulator, controller, ctx = _fresh_diagram(LinearModel())
    simulator.AdvanceTo(0.19)
    u = controller.GetOutputPort("joint_velocities").Eval(ctx)
    assert np.all(np.isfinite(u)) and 0 < np.linalg.norm(u) <= 1.0 + 1e-9
    assert u[6] == 0.0  # w2 is not controlled without joint angles
    assert controller.state(ctx).iterations == 6  # steps at 0, 1/30, ..., 5/30 s
    assert controller.GetOutputPort("error").Eval(ctx)[0] == controller.state(ctx).error
    assert controller.GetOutputPort("done").Eval(ctx)[0] == 0.0
    assert [controller.get_input_port(i).get_name()
            for i in range(controller.num_input_ports())] == ["poses", "goal_poses"]


def _tiny_encoder(kind="sepn"):
    torch.manual_seed(0)
    return PoseEncoder(LearnedPoses(build_model(ModelConfig(kind=kind, height=32, width=32)),
                                    "fp32"))


def test_encoder_has_the_ports_its_net_needs():
    assert [p.get_name() for p in (_tiny_encoder("sepn_ja").get_input_port(i)
                                   for i in range(2))] == ["point_cloud", "joint_angles"]
    depth_only = _tiny_encoder()
    assert depth_only.num_input_ports() == 1
    context = depth_only.CreateDefaultContext()
    cloud = np.random.default_rng(0).uniform(0.5, 2.0, (3, 32, 32)).astype(np.float32)
    depth_only.get_input_port().FixValue(context, AbstractValue.Make(cloud))
    poses = depth_only.get_output_port().Eval(context)
    assert poses.shape == (8, 3, 4) and poses.dtype == np.float32 and np.isfinite(poses).all()


def test_pose_jitter_is_seeded_by_the_frame_and_its_scale_is_the_std():
    poses = LearnedPoses(build_model(ModelConfig(kind="sepn", height=32, width=32)), "fp32")
    rng = np.random.default_rng(0)
    a, b = (rng.uniform(0.5, 2.0, (3, 32, 32)).astype(np.float32) for _ in range(2))
    jittered = JitteredPoses(poses, 1e-3, seed=1)
    assert np.array_equal(jittered(a), jittered(a))  # a function of the frame: no state
    noise = [jittered(x) - poses(x) for x in (a, b)] + [JitteredPoses(poses, 1e-3, 2)(a)
                                                         - poses(a)]
    assert not np.allclose(noise[0], noise[1]) and not np.allclose(noise[0], noise[2])
    assert 0.8e-3 < np.std(noise) < 1.2e-3 and jittered(a).dtype == np.float32
    with pytest.raises(ValueError, match="pose_jitter"):
        ServoConfig(pose_jitter=-1.0).validate()


@pytest.mark.parametrize("bad", ["nan", "empty"])
def test_bad_depth_frame_holds_zero_velocity_and_raises_the_flag(bad):
    """A bad frame reaches the encoder: its NaN poses stop the controller, failed."""
    cloud = np.ones((3, 32, 32), np.float32)
    if bad == "nan":
        cloud[0, 2, 3] = np.nan
    else:
        cloud[:] = 0.0
    encoder = _tiny_encoder()
    builder = DiagramBuilder()
    builder.AddSystem(encoder)
    controller = builder.AddSystem(PoseController(LinearModel(m=96, num_poses=8),
                                                  ServoConfig()))
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(cloud)))
    goal = builder.AddSystem(ConstantValueSource(AbstractValue.Make(np.zeros((8, 3, 4)))))
    builder.Connect(source.get_output_port(), encoder.get_input_port())
    builder.Connect(encoder.get_output_port(), controller.GetInputPort("poses"))
    builder.Connect(goal.get_output_port(), controller.GetInputPort("goal_poses"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.1)
    ctx = controller.GetMyContextFromRoot(simulator.get_context())
    assert np.all(controller.GetOutputPort("joint_velocities").Eval(ctx) == 0.0)
    assert controller.GetOutputPort("failed").Eval(ctx)[0] == 1.0
    assert "bad observation: poses hold NaN" in controller.state(ctx).reason
    assert controller.state(ctx).iterations == 0


def _residuals(kind, net, start, goal, joints):
    """The residual a controller forms for ``net`` from two station observations."""
    if kind.startswith("sepn"):
        poses = LearnedPoses(net, "fp32")
        return LearnedTransition(net).residuals(
            poses(start["point_cloud"], start["joint_angles"]),
            poses(goal["point_cloud"], goal["joint_angles"]), joints)
    return PointSpaceModel(net, "fp32").residuals(
        start["point_cloud"], start["part_image"], start["link_poses"], goal["link_poses"],
        start["joint_angles"], joints)


def test_learned_and_point_space_models_give_residuals_and_gradients(station, sim_config):
    """Untrained nets through the servo models: shapes, and autograd = FD."""
    torch.manual_seed(0)
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, sim_config.arm.initial_positions)
    start = observe(station, context)
    set_arm_positions(station, context, np.add(sim_config.arm.initial_positions, 0.2))
    goal = observe(station, context)
    joints = np.arange(6)
    for kind in ("sepn", "sepn_ja", "se3net", "flow_ja"):
        net = build_model(ModelConfig(kind=kind, height=60, width=80))
        for p in net.parameters():  # make the control matter in an untrained net
            p.data.add_(0.05 * torch.randn_like(p))
        r = _residuals(kind, net, start, goal, joints)
        r0, J = finite_difference_jacobian(r, 6, 1e-2)
        assert np.all(np.isfinite(J)) and np.abs(J).max() > 0, kind
        r0_autograd, grad = r.gradient(1000.0)
        np.testing.assert_allclose(r0_autograd, r0, rtol=1e-4, atol=1e-6)
        fd_grad = -backprop_step(r0, J, 1000.0)
        cosine = grad @ fd_grad / (np.linalg.norm(grad) * np.linalg.norm(fd_grad))
        assert cosine > 0.9, (kind, cosine)


def test_kinematic_transition_is_the_plants_kinematics(station, sim_config):
    """The oracle's transition, from the true link poses alone, predicts what the plant's
    forward kinematics gives at q + u dt."""
    plant = station.GetSubsystemByName("plant")
    transition = KinematicTransition(plant, 1.0 / 30)
    context = station.CreateDefaultContext()
    link_poses = station.GetOutputPort("baxter.link_poses_in_camera")
    q = np.add(sim_config.arm.initial_positions, 0.1)
    set_arm_positions(station, context, q)
    poses = link_poses.Eval(context)[:, :3, :].copy()
    controls = np.random.default_rng(0).uniform(-1, 1, (3, 7))
    predicted = transition.rollout(poses, controls)
    for u, prediction in zip(controls, predicted, strict=True):
        set_arm_positions(station, context, q + u / 30)
        np.testing.assert_allclose(prediction, link_poses.Eval(context)[:, :3, :], atol=1e-12)


@pytest.mark.parametrize("head", ["fc", "keypoints"])
def test_bf16_servo_matches_fp32_on_the_shipped_model(station, sim_config, head):
    """Control runs the encoder in bf16 where "auto" measures it faster: on the shipped
    depth-only model, with either pose head (the keypoint head over its trained encoder
    and transition: ``keypoint_nets``), its poses and Gauss-Newton steps must match
    fp32's."""
    context = station.CreateDefaultContext()
    clouds = []
    for offset in (0.0, 0.15, -0.15):
        set_arm_positions(station, context, np.add(sim_config.arm.initial_positions, offset))
        clouds.append(observe(station, context)["point_cloud"])
    path = MODELS_DIR / "checkpoints" / "sepn_cpu_60x80.pt"
    load = (lambda: load_model(path)[0]) if head == "fc" else (lambda: keypoint_net(path))
    net32, net16 = load(), load()
    assert net32.config.pose_head == head
    fp32, bf16 = LearnedPoses(net32, "fp32"), LearnedPoses(net16, "bf16")
    joints = np.arange(6)
    for cloud, goal in ((clouds[0], clouds[1]), (clouds[2], clouds[0])):
        p32, p16 = fp32(cloud), bf16(cloud)
        spread = np.abs(fp32(goal) - p32).max()
        assert np.abs(p16 - p32).max() < 0.1 * spread
        steps = []
        for poses, net in ((p32, net32), (p16, net16)):
            r = LearnedTransition(net).residuals(poses, fp32(goal), joints)
            r0, J = finite_difference_jacobian(r, 6, 1e-3)
            steps.append(gauss_newton_step(r0, J, 1e-4))
        cosine = steps[0] @ steps[1] / np.linalg.norm(steps[0]) / np.linalg.norm(steps[1])
        assert cosine > 0.95, cosine


def test_servo_config_loads_nested_from_yaml_and_takes_dotted_overrides():
    from pydrake.common.yaml import yaml_load_typed

    from sepn_drake.config import ConfigError
    from sepn_drake.control.servo_config import apply_overrides, setting_keys

    config = yaml_load_typed(schema=ServoConfig, data="method: mpc\nstop:\n  max_steps: 7\n"
                             "monitor:\n  window: 0\nmpc:\n  horizon: 4\n",
                             defaults=ServoConfig())
    assert (config.method, config.stop.max_steps, config.monitor.window,
            config.mpc.horizon) == ("mpc", 7, 0, 4)
    assert config.stop.below == StopConfig().below and config.mpc.samples == 64
    changed = apply_overrides(config, {"mpc.planner": "ilqr", "u_max": 0.5})
    assert (changed.mpc.planner, changed.u_max, config.mpc.planner) == ("ilqr", 0.5, "mppi")
    assert "runtime.precision" in setting_keys() and "mpc" not in setting_keys()
    with pytest.raises(ConfigError, match=r"mpc\.horizn: not a servo setting"):
        apply_overrides(config, {"mpc.horizn": 3})


@pytest.mark.parametrize("key,value", [("metric.bank", "outputs/metrics/bank.npz"),
                                       ("metric.neighbours", 3)])
def test_the_retired_state_dependent_metric_is_refused_by_name(key, value):
    """The state-dependent metric (issue 33's study) was retired in issue 39: its keys are
    no settings any more, and an override or a sweep's --servo naming one says so."""
    from sepn_drake.config import ConfigError
    from sepn_drake.control.servo_config import apply_overrides, check_keys, setting_keys
    from sepn_drake.experiments.sweep import parse_overrides

    assert not [k for k in setting_keys() if k.startswith("metric")]
    retired = rf"{key}: the state-dependent metric was retired in issue 39"
    with pytest.raises(ConfigError, match=retired):
        apply_overrides(ServoConfig(), {key: value})
    with pytest.raises(ConfigError, match=rf"--servo {retired}"):
        check_keys([key])
    with pytest.raises(ConfigError, match=rf"--servo {retired}"):
        parse_overrides([f"{key}={value}"])
