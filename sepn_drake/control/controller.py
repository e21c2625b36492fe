"""Reactive control in a learned (or true) pose space: the paper's Algorithm 1.

The algorithm is split from the Drake plumbing so it can be tested on its own:

- a residual function r(U) (``sepn_drake.control.servo_models``) predicts, for a batch of
  controls, the prediction one period ahead minus the goal (pose space: poses minus goal
  poses; point space: predicted points minus their ground-truth-associated goal points);
- ``gauss_newton_step`` / ``backprop_step`` compute a control from that residual, with a
  finite-difference Jacobian from one batched evaluation (eps 1e-3, damping 1e-4);
- ``ServoLogic`` holds the loop's bookkeeping (step size and its decay, stop rules,
  thresholds relative to the task's initial error, the model monitor) in a ``ServoState``
  of fixed size: the run's history is recorded outside it (``closed_loop.ServoRun``);
- ``PoseController`` and ``PointSpaceController`` (LeafSystems) run one step per period,
  at 30 Hz by default, with that state in their Context.
"""

import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from ..learning.precision import check_precision
from ..sim.baxter_model import NUM_JOINTS
from .runtimes import RUNTIMES
from .servo_models import point_cloud_problem

# Algorithm 1's two steps, Gauss-Newton and the gradient of the error, and the
# receding-horizon planner over the transition (PoseMPC, sepn_drake.control.mpc).
METHODS = ("gn", "backprop", "mpc")


@dataclasses.dataclass
class ServoConfig:
    """Constants of the controller (the original's, with thresholds made relative)."""

    # "gn" (Gauss-Newton) or "backprop" (gradient of the error): METHODS.
    method: str = "gn"
    # Maximum joint speed (rad/s); the command is u_max * step / ||step||.
    u_max: float = 1.0
    # Control rate (Hz); the model predicts one period ahead.
    rate_hz: float = 30.0
    # Finite-difference step on the controls and Gauss-Newton damping (lambda).
    fd_eps: float = 1e-3
    damping: float = 1e-4
    # The step size decays by this factor each step once the error is below
    # decay_below x the initial error (the original: 0.975 once its error fell below 1).
    decay: float = 0.975
    decay_below: float = 0.05
    # Stop when the error falls below stop_below x the initial error, after max_steps,
    # or when the error rose max_rises times in a row.
    # 1e-5 helps the noise-trained depth-only models on a 33-task development set but
    # doubles the clean iterations and never fires under sensor noise (docs/results.md).
    stop_below: float = 1e-4
    max_steps: int = 200
    max_rises: int = 10
    # An initial error below this means the model cannot tell start and goal apart
    # (a collapsed pose space): the servo fails instead of "converging" at step 0.
    min_initial_error: float = 1e-9
    # Joints the servo moves (0-based, s0..w2); the others get zero velocity.
    controlled_joints: list[int] = dataclasses.field(default_factory=lambda: [0, 1, 2, 3, 4, 5])
    # Error = error_scale x 0.5 x mean squared residual (the original's x1000).
    error_scale: float = 1000.0
    # Model monitor: over the last monitor_window steps, the transition's one-step
    # prediction of the residual is compared with the residual then observed. When it
    # predicts no better than "no motion" would have (skill below monitor_min_skill) while
    # the servo commands real motion (mean predicted step at least monitor_min_motion x
    # the first step's), the model is wrong about what it sees: the servo stops, failed.
    # 0 disables it.
    # It watches while the error is above monitor_above x the initial error: near the
    # goal the sensor's noise, not the model, dominates the one-step change.
    monitor_window: int = 10
    monitor_min_skill: float = 0.0
    monitor_min_motion: float = 0.1
    monitor_above: float = 0.05
    # Torch threads while a learned model runs in the closed loop (closed_loop.run_task):
    # fixed, so that a task's result does not depend on how many cores or workers ran it.
    threads: int = 1
    # Learned models' convolutions: "auto" (bf16 + channels-last where the CPU has bf16
    # matrix units, else fp32), "fp32" or "bf16".
    precision: str = "auto"
    # SE3-Pose-Nets' pose path (the per-frame encoder call) on "eager" PyTorch, or on
    # "openvino", "onnxruntime" (fp32 only), "openvino_int8" (fp32 only; int8
    # convolutions, needs calibration_data) or "compile" (torch.compile): the runtimes of
    # sepn_drake.control.runtimes (pip install -e ".[fast]" for all but compile).
    runtime: str = "eager"
    # SE3-Pose-Nets: a PoseFilter between encoder and controller fuses each encoded pose
    # set with the transition's one-period prediction, weight pose_filter_gain on the
    # encoder (encoder.PoseFilter); off by default.
    pose_filter: bool = False
    pose_filter_gain: float = 0.3
    # A sensitivity probe, off (0) by default: Gaussian noise of this std (m, and unitless
    # for the rotation entries) added to every pose a learned encoder returns, seeded by
    # pose_jitter_seed and the frame itself (servo_models.JitteredPoses). Sweeps with a
    # few seeds at ~1e-6 (fp32 rounding) tell a servo outcome that holds from one that
    # turns on the encoder's last bits (docs/results.md).
    pose_jitter: float = 0.0
    pose_jitter_seed: int = 0
    # The goal poses: the pose source's output averaged over this many frames of the goal
    # scene (each with its own sensor noise; closed_loop.goal_poses).
    goal_frames: int = 1
    # Recorded shards (a scripts/collect_data.py directory) at the model's resolution,
    # whose "val" point clouds calibrate the int8 ranges of runtime "openvino_int8"; read
    # only for that runtime.
    calibration_data: str = ""
    # PoseMPC (method "mpc", sepn_drake.control.mpc): every period it plans mpc_horizon
    # controls, each held mpc_step periods (move blocking: mpc_horizon x mpc_step periods
    # ahead in mpc_horizon transition calls per rollout), over the transition with
    # mpc_planner "mppi" (sampling) or "ilqr", mpc_iterations planner iterations
    # (warm-started from last period's plan), and commands the plan's first control.
    mpc_planner: str = "mppi"
    mpc_horizon: int = 8
    mpc_step: int = 3
    mpc_iterations: int = 2
    # MPPI: mpc_samples rollouts per iteration, with noise of std mpc_noise x u_max (x the
    # Gauss-Newton speed where that is less: near the goal) and temperature
    # mpc_temperature x (median - best rollout cost); mpc_seed seeds each period's noise.
    mpc_samples: int = 64
    mpc_noise: float = 0.5
    mpc_temperature: float = 0.1
    mpc_seed: int = 0
    # The plan's cost: the pose error at each planned step over the current one (weight 1,
    # the last step 1 + mpc_terminal), plus mpc_smoothness x ||u_t - u_{t-1}||^2 / u_max^2.
    mpc_terminal: float = 1.0
    # The pose error measured "joint": through Gauss-Newton's metric (each joint's error
    # counts alike), "pose": the plain mean square of the residual, or "auto": pose until
    # the error is below decay_below x the initial error, joint from there (the metric is
    # a linearisation: far from the goal it misled the wrist roll the wrong way round).
    mpc_cost: str = "auto"
    mpc_smoothness: float = 0.05
    # "joint": every joint's speed within u_max (the joints' velocity limit); "norm": the
    # command's norm within u_max, as Gauss-Newton's.
    mpc_velocity_limit: str = "joint"
    # Smooth controls: no joint's command changes by more than mpc_max_accel / rate_hz from
    # one period to the next (rad/s^2; 10: full speed from rest in 3 periods).
    mpc_max_accel: float = 10.0
    # Keep-out boxes in the camera frame, [x_min, y_min, z_min, x_max, y_max, z_max] (m),
    # that no pose's origin (for the oracle: no link's origin) may enter. PoseMPC costs a
    # pose within keepout_margin of a box keepout_weight x (depth / margin)^2; every
    # method's run counts the steps a true link origin was inside one as violations
    # (closed_loop.run_task, which adds the task's own boxes).
    keepout_boxes: list[list[float]] = dataclasses.field(default_factory=list)
    keepout_margin: float = 0.03
    keepout_weight: float = 1000.0

    def validate(self) -> None:
        check_precision(self.precision, "servo precision")
        if self.runtime not in RUNTIMES:
            raise ValueError(f"servo runtime {self.runtime!r} is not one of {RUNTIMES}.")
        if self.runtime == "openvino_int8" and not self.calibration_data:
            raise ValueError("servo runtime 'openvino_int8' needs calibration point clouds: "
                             "set calibration_data to a directory of recorded shards at the "
                             "model's resolution (--servo runtime=openvino_int8 "
                             "precision=fp32 calibration_data=data/sim).")
        if self.method not in METHODS:
            raise ValueError(f"servo method {self.method!r} is not one of {METHODS}.")
        if not 0.0 < self.pose_filter_gain <= 1.0 or self.goal_frames < 1:
            raise ValueError(f"pose_filter_gain ({self.pose_filter_gain}) must be in (0, 1] "
                             f"and goal_frames ({self.goal_frames}) >= 1.")
        if not self.pose_jitter >= 0.0:
            raise ValueError(f"servo pose_jitter ({self.pose_jitter}) must be >= 0.")
        if self.monitor_window < 0 or self.threads < 1:
            raise ValueError(f"monitor_window ({self.monitor_window}) must be >= 0 and "
                             f"threads ({self.threads}) >= 1.")
        self._validate_mpc()
        bad = [j for j in self.controlled_joints if not 0 <= j < NUM_JOINTS]
        if bad or not self.controlled_joints:
            raise ValueError(f"controlled_joints {self.controlled_joints} must be a non-empty "
                             f"subset of 0..{NUM_JOINTS - 1}.")


    def _validate_mpc(self) -> None:
        """The PoseMPC settings (checked for every method: a sweep's overrides are shared)."""
        if self.mpc_planner not in ("mppi", "ilqr"):
            raise ValueError(f"servo mpc_planner {self.mpc_planner!r} is not 'mppi' or "
                             "'ilqr'.")
        if self.mpc_cost not in ("joint", "pose", "auto"):
            raise ValueError(f"servo mpc_cost {self.mpc_cost!r} is not 'joint', 'pose' or "
                             "'auto'.")
        if self.mpc_velocity_limit not in ("joint", "norm"):
            raise ValueError(f"servo mpc_velocity_limit {self.mpc_velocity_limit!r} is not "
                             "'joint' or 'norm'.")
        for name in ("mpc_horizon", "mpc_step", "mpc_iterations", "mpc_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"servo {name} ({getattr(self, name)}) must be >= 1.")
        if self.mpc_planner == "mppi" and self.mpc_samples < 4:
            raise ValueError(f"servo mpc_samples ({self.mpc_samples}) must be >= 4: MPPI "
                             "keeps three of its rollouts for the last plan, Gauss-Newton "
                             "and standing still.")
        for name in ("mpc_noise", "mpc_temperature", "mpc_max_accel", "keepout_margin"):
            if not getattr(self, name) > 0:
                raise ValueError(f"servo {name} ({getattr(self, name)}) must be > 0.")
        for name in ("mpc_terminal", "mpc_smoothness", "keepout_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"servo {name} ({getattr(self, name)}) must be >= 0.")
        for i, box in enumerate(self.keepout_boxes):
            if len(box) != 6 or not np.all(np.isfinite(box)) or \
                    not np.all(np.less(box[:3], box[3:])):
                raise ValueError(f"servo keepout_boxes[{i}] = {box} must be [x_min, y_min, "
                                 "z_min, x_max, y_max, z_max] in the camera frame (m), each "
                                 "min below its max.")

# ----------------------------------------------------------------------------------------
# The step


def error_of(residual: np.ndarray, scale: float) -> float:
    return float(scale * 0.5 * np.mean(np.square(residual)))


def finite_difference_jacobian(residuals, n: int, eps: float):
    """r(0) (m,) and J (n, m) with J[i] = (r(eps e_i) - r(0)) / eps, from ONE batched call
    of ``residuals`` on the (n + 1, n) controls [0; eps I]."""
    controls = np.vstack([np.zeros((1, n)), eps * np.eye(n)])
    r = np.asarray(residuals(controls), dtype=np.float64).reshape(n + 1, -1)
    return r[0], (r[1:] - r[0]) / eps


def gauss_newton_step(r0: np.ndarray, J: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares: the u minimising ||r0 + J^T u||^2 + damping ||u||^2."""
    n = J.shape[0]
    return -np.linalg.solve(J @ J.T + damping * np.eye(n), J @ r0)


def backprop_step(r0: np.ndarray, J: np.ndarray, scale: float) -> np.ndarray:
    """Minus the gradient, at u = 0, of scale * 0.5 * mean(r(u)^2)."""
    return -scale * (J @ r0) / r0.size


# ----------------------------------------------------------------------------------------
# The loop's bookkeeping


@dataclasses.dataclass
class ServoState:
    """Everything the servo remembers between steps (kept in the Context), of fixed size."""

    command: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(NUM_JOINTS))
    step_size: float = 1.0
    # Steps that measured an error, the first error (e0) and the latest.
    iterations: int = 0
    first_error: float = float("nan")
    error: float = float("nan")
    rises: int = 0
    # The model monitor: the residual observed last step and the one the model predicted
    # for this step (after the command it chose); per step a record (|observed -
    # predicted|, |observed - last|, |predicted - last|): the latest, how many so far, the
    # last monitor_window (oldest first) and the first record's predicted motion.
    last_residual: object = None
    predicted_residual: object = None
    surprise: tuple | None = None
    surprise_count: int = 0
    recent_surprise: tuple = ()
    first_motion: float = float("nan")
    # A planner's (PoseMPC) control sequence (horizon, len(joints)), its next step's warm
    # start; None for the one-step methods.
    plan: object = None
    # Milliseconds the latest step took to compute its command (planning included).
    compute_ms: float = float("nan")
    done: bool = False
    failed: bool = False
    reason: str = ""


class ServoLogic:
    """One iteration of Algorithm 1 given a residual function; no Drake in here."""

    def __init__(self, config: ServoConfig):
        config.validate()
        self.config = config
        self.joints = np.asarray(config.controlled_joints)

    def step(self, state: ServoState, residuals) -> ServoState:
        """Returns the next state; ``residuals(U)`` maps (B, len(joints)) controls (rad/s)
        to (B, m) residuals."""
        c = self.config
        if state.done:
            return dataclasses.replace(state, command=np.zeros(NUM_JOINTS))
        s = dataclasses.replace(state)
        started = time.perf_counter()
        r0, J, gradient = self._linearise(residuals)
        error = error_of(r0, c.error_scale)
        if not np.isfinite(error):
            return self.stop(s, "non-finite error", failed=True)
        if s.iterations and error > s.error:
            s.rises += 1
        elif s.iterations:
            s.rises = 0
        s.iterations += 1
        s.error = error
        if s.iterations == 1:
            s.first_error = error
        stop = self._stop_rule(s, r0)
        if stop:
            return self.stop(s, *stop)
        if error < c.decay_below * s.first_error:
            s.step_size *= c.decay
        s.command = self._command(s, r0, J, gradient, residuals)
        if not np.all(np.isfinite(s.command)):  # never send the station NaN
            return self.stop(s, "non-finite command", failed=True)
        s.compute_ms = 1e3 * (time.perf_counter() - started)
        # A model trained on frame pairs h periods apart predicts h periods ahead
        # (``residuals.horizon``; None: residuals not comparable step to step).
        horizon = getattr(residuals, "horizon", 1.0)
        if c.monitor_window and horizon:
            u = s.command[self.joints][None]
            predicted = np.asarray(residuals(u), np.float64).reshape(-1)
            s.last_residual = r0
            s.predicted_residual = r0 + (predicted - r0) / horizon
        return s

    def _stop_rule(self, s: ServoState, r0: np.ndarray) -> tuple | None:
        """(reason, failed) when a stop rule fires on this step's error, else None."""
        c = self.config
        e0 = s.first_error
        if e0 < c.min_initial_error:
            return ("initial error too small: the model does not distinguish start and "
                    "goal", True)
        if s.iterations > 1 and s.error < c.stop_below * e0:
            return "converged", False
        if s.rises >= c.max_rises:
            return f"error rose {c.max_rises} times in a row", True
        wrong = self._monitor(s, r0)
        if wrong:
            return wrong, True
        if s.iterations > c.max_steps:
            return "maximum steps", False
        return None

    def _linearise(self, residuals) -> tuple:
        """r(0) and either the finite-difference Jacobian J or the error's gradient."""
        c = self.config
        if c.method == "backprop" and hasattr(residuals, "gradient"):
            r0, gradient = residuals.gradient(c.error_scale)  # by backpropagation
            return r0, None, gradient
        r0, J = finite_difference_jacobian(residuals, len(self.joints), c.fd_eps)
        return r0, J, None

    def _command(self, s: ServoState, r0, J, gradient, residuals) -> np.ndarray:
        c = self.config
        if c.method == "gn":
            direction = gauss_newton_step(r0, J, c.damping)
            # Gauss-Newton's step is itself the velocity that reaches the goal in one period
            # under the linearised model: never command more than that.
            speed = min(c.u_max * s.step_size, float(np.linalg.norm(direction)))
        else:
            direction = -gradient if J is None else backprop_step(r0, J, c.error_scale)
            speed = c.u_max * s.step_size
        norm = float(np.linalg.norm(direction))
        u = np.zeros(NUM_JOINTS)
        if norm > 0 and np.isfinite(norm):
            u[self.joints] = speed * direction / norm
        return u

    def _monitor(self, s: ServoState, r0: np.ndarray) -> str:
        """Records how well last step's prediction matched ``r0``; returns why the model
        is wrong, or ''."""
        c = self.config
        if not c.monitor_window or s.predicted_residual is None \
                or s.predicted_residual.shape != r0.shape:  # point space: pixels change
            return ""
        s.surprise = (float(np.linalg.norm(r0 - s.predicted_residual)),
                      float(np.linalg.norm(r0 - s.last_residual)),
                      float(np.linalg.norm(s.predicted_residual - s.last_residual)))
        s.surprise_count += 1
        if s.surprise_count == 1:
            s.first_motion = s.surprise[2]
        s.recent_surprise = (s.recent_surprise + (s.surprise,))[-c.monitor_window:]
        if len(s.recent_surprise) < c.monitor_window \
                or s.error < c.monitor_above * s.first_error:
            return ""
        missed, still, moved = np.array(s.recent_surprise).sum(0)
        skill = 1.0 - missed / max(still, 1e-12)
        if moved >= c.monitor_min_motion * s.first_motion * c.monitor_window \
                and skill < c.monitor_min_skill:
            return (f"model monitor: over the last {c.monitor_window} steps the model "
                    f"predicted the next observation no better than no motion (skill "
                    f"{skill:.2f} < {c.monitor_min_skill}): what it sees is not what it "
                    "predicts")
        return ""

    @staticmethod
    def stop(s: ServoState, reason: str, failed: bool = False) -> ServoState:
        return dataclasses.replace(s, done=True, failed=failed, reason=reason,
                                   command=np.zeros(NUM_JOINTS))


# ----------------------------------------------------------------------------------------
# The controller systems


class BadObservation(ValueError):
    """The observation cannot be used (NaNs, no depth)."""


class _Controller(LeafSystem):
    """What both controllers share: one ``ServoLogic`` step per period (``rate_hz``, first at
    t = 0) with its ``ServoState`` in the Context, and the outputs ``joint_velocities``
    (7, rad/s), ``error`` (1; NaN before the first step), ``done`` (1) and ``failed`` (1).
    Once done, the state is latched: zero velocity, the inputs no longer read. A subclass
    declares its inputs and forms the residual from them (``_residuals``)."""

    def __init__(self, config: ServoConfig, logic: ServoLogic | None = None):
        super().__init__()
        self._logic = logic or ServoLogic(config)
        self._state = self.DeclareAbstractState(AbstractValue.Make(ServoState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.rate_hz, 0.0, self._update)
        outputs = {"joint_velocities": (NUM_JOINTS, lambda s: s.command),
                   "error": (1, lambda s: [s.error]),
                   "done": (1, lambda s: [float(s.done)]),
                   "failed": (1, lambda s: [float(s.failed)])}
        for name, (size, value) in outputs.items():
            self.DeclareVectorOutputPort(
                name, size, self._output(value),
                prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def state(self, context) -> ServoState:
        return context.get_abstract_state(int(self._state)).get_value()

    @property
    def controlled_joints(self) -> np.ndarray:
        """The joints this controller moves (0-based, s0..w2)."""
        return self._logic.joints

    def _output(self, value):
        def calc(context, output):
            output.SetFromVector(value(self.state(context)))

        return calc

    def _update(self, context, state):
        current = self.state(context)
        if current.done:
            return  # latched: the state (and its zero command) stays as it is
        try:
            new = self._logic.step(current, self._residuals(context))
        except BadObservation as e:
            new = self._logic.stop(current, f"bad observation: {e}", failed=True)
        state.get_mutable_abstract_state(int(self._state)).set_value(new)

    def _residuals(self, context):
        raise NotImplementedError


class PoseController(_Controller):
    """Algorithm 1 in pose space. Inputs ``poses`` and ``goal_poses``: (K, 3, 4) arrays in
    the camera frame, from a ``PoseEncoder`` (the goal's from a goal point cloud), a
    ``TruePoses`` source (the oracle) or any other source. ``transition`` predicts them one
    period ahead (``LearnedTransition``, ``KinematicTransition``). ``logic``: the step
    (default ``ServoLogic``; ``mpc.PoseMPC`` passes its planner)."""

    def __init__(self, transition, config: ServoConfig, logic: ServoLogic | None = None):
        super().__init__(config, logic)
        self._transition = transition
        self._shape = (transition.num_poses, 3, 4)
        blank = AbstractValue.Make(np.zeros(self._shape))
        self._poses = self.DeclareAbstractInputPort("poses", blank)
        self._goal = self.DeclareAbstractInputPort("goal_poses", blank)

    def _residuals(self, context):
        poses, goal = self._inputs(context)
        return self._transition.residuals(poses, goal, self._logic.joints)

    def _inputs(self, context) -> tuple:
        """The poses and goal poses, checked."""
        poses, goal = self._poses.Eval(context), self._goal.Eval(context)
        for name, value in (("poses", poses), ("goal_poses", goal)):
            if np.shape(value) != self._shape:
                raise ValueError(f"{type(self).__name__} input {name} has shape {np.shape(value)}, "
                                 f"but its transition works on {self._shape}: connect the "
                                 "pose source of the same model.")
            if not np.all(np.isfinite(value)):
                raise BadObservation(f"{name} hold NaN or infinite values (a PoseEncoder "
                                     "gives NaN for a point cloud with NaN, infinity or no "
                                     "depth)")
        return poses, goal


class PointSpaceController(_Controller):
    """Algorithm 1 in point space, for the SE3-Net and flow-net baselines (``model``: a
    ``PointSpaceModel``). Inputs ``point_cloud`` ((3, H, W), metres), ``joint_angles`` (7;
    +JA nets only), and the station's ground truth for the data association:
    ``part_image`` ((H, W) part ids), ``link_poses`` ((7, 4, 4), in the camera frame) and
    ``goal_link_poses`` (the same at the goal)."""

    def __init__(self, model, config: ServoConfig):
        super().__init__(config)
        self._model = model
        h, w = model.image_shape
        link_poses = AbstractValue.Make(np.zeros((NUM_JOINTS, 4, 4)))
        self._cloud = self.DeclareAbstractInputPort(
            "point_cloud", AbstractValue.Make(np.zeros((3, h, w), np.float32)))
        self._q = self.DeclareVectorInputPort("joint_angles", NUM_JOINTS) \
            if model.joint_angles else None
        self._parts = self.DeclareAbstractInputPort(
            "part_image", AbstractValue.Make(np.zeros((h, w), np.uint8)))
        self._link_poses = self.DeclareAbstractInputPort("link_poses", link_poses)
        self._goal = self.DeclareAbstractInputPort("goal_link_poses", link_poses)

    def _residuals(self, context):
        points = self._cloud.Eval(context)
        problem = point_cloud_problem(points)
        if problem:
            raise BadObservation(problem)
        q = None if self._q is None else self._q.Eval(context)
        return self._model.residuals(points, self._parts.Eval(context),
                                     self._link_poses.Eval(context),
                                     self._goal.Eval(context), q, self._logic.joints)
