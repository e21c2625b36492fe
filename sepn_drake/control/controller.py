"""Reactive control in a learned (or true) pose space: the paper's Algorithm 1.

The algorithm is split from the Drake plumbing so it can be tested on its own:

- a *servo model* turns an observation into a state and predicts the residual
  r(u) = prediction(state, u) - target for a batch of controls u (pose space: poses
  after one step minus goal poses; point space: predicted points minus their
  ground-truth-associated goal points);
- ``gauss_newton_step`` / ``backprop_step`` compute a control from that residual, with a
  finite-difference Jacobian from one batched evaluation (eps 1e-3, damping 1e-4);
- ``ServoLogic`` holds the loop's bookkeeping (step size and its decay, error history,
  stop rules, thresholds relative to the task's initial error);
- ``PoseSpaceServo`` (a LeafSystem) runs one step per period, at 30 Hz by default, with
  all of that state in its Context.
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from ..sim.baxter_model import NUM_JOINTS


@dataclasses.dataclass
class ServoConfig:
    """Constants of the controller (the original's, with thresholds made relative)."""

    # "gn" (Gauss-Newton) or "backprop" (gradient of the error).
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
    # sepn_drake.control.runtimes (pip install 'sepn_drake[fast]' for all but compile).
    runtime: str = "eager"
    # Recorded shards (a scripts/collect_data.py directory) at the model's resolution,
    # whose "val" point clouds calibrate the int8 ranges of runtime "openvino_int8"; read
    # only for that runtime.
    calibration_data: str = ""

    def validate(self) -> None:
        from .runtimes import RUNTIMES

        if self.precision not in ("auto", "fp32", "bf16"):
            raise ValueError(f"servo precision {self.precision!r} is not 'auto', 'fp32' or "
                             "'bf16'.")
        if self.runtime not in RUNTIMES:
            raise ValueError(f"servo runtime {self.runtime!r} is not one of {RUNTIMES}.")
        if self.runtime == "openvino_int8" and not self.calibration_data:
            raise ValueError("servo runtime 'openvino_int8' needs calibration point clouds: "
                             "set calibration_data to a directory of recorded shards at the "
                             "model's resolution (--servo runtime=openvino_int8 "
                             "precision=fp32 calibration_data=data/sim).")
        if self.method not in ("gn", "backprop"):
            raise ValueError(f"servo method {self.method!r} is not 'gn' or 'backprop'.")
        if self.monitor_window < 0 or self.threads < 1:
            raise ValueError(f"monitor_window ({self.monitor_window}) must be >= 0 and "
                             f"threads ({self.threads}) >= 1.")
        bad = [j for j in self.controlled_joints if not 0 <= j < NUM_JOINTS]
        if bad or not self.controlled_joints:
            raise ValueError(f"controlled_joints {self.controlled_joints} must be a non-empty "
                             f"subset of 0..{NUM_JOINTS - 1}.")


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
    """Everything the servo remembers between steps (kept in the Context)."""

    command: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(NUM_JOINTS))
    step_size: float = 1.0
    errors: list = dataclasses.field(default_factory=list)
    joint_history: list = dataclasses.field(default_factory=list)
    rises: int = 0
    # The residual observed last step and the one the model predicted for this step (after
    # the command it chose); per step, |observed - predicted|, |observed - last| and
    # |predicted - last| (the model monitor's record).
    last_residual: object = None
    predicted_residual: object = None
    surprise: list = dataclasses.field(default_factory=list)
    done: bool = False
    failed: bool = False
    reason: str = ""
    target: object = None


class ServoLogic:
    """One iteration of Algorithm 1 given a residual function; no Drake in here."""

    def __init__(self, config: ServoConfig):
        config.validate()
        self.config = config
        self.joints = np.asarray(config.controlled_joints)

    def step(self, state: ServoState, residuals, joint_positions=None) -> ServoState:
        """Returns the next state; ``residuals(U)`` maps (B, len(joints)) controls (rad/s)
        to (B, m) residuals, or raises ``BadObservation``."""
        c = self.config
        s = dataclasses.replace(state, errors=list(state.errors),
                                joint_history=list(state.joint_history),
                                surprise=list(state.surprise))
        if s.done:
            s.command = np.zeros(NUM_JOINTS)
            return s
        if joint_positions is not None:
            s.joint_history.append(np.asarray(joint_positions, float).copy())
        if c.method == "backprop" and hasattr(residuals, "gradient"):
            r0, gradient = residuals.gradient(c.error_scale)  # by backpropagation
            J = None
        else:
            r0, J = finite_difference_jacobian(residuals, len(self.joints), c.fd_eps)
        error = error_of(r0, c.error_scale)
        if not np.isfinite(error):
            return self._stop(s, "non-finite error", failed=True)
        if s.errors and error > s.errors[-1]:
            s.rises += 1
        elif s.errors:
            s.rises = 0
        s.errors.append(error)
        e0 = s.errors[0]
        if e0 < c.min_initial_error:
            return self._stop(s, "initial error too small: the model does not distinguish "
                                 "start and goal", failed=True)
        if len(s.errors) > 1 and error < c.stop_below * e0:
            return self._stop(s, "converged")
        if s.rises >= c.max_rises:
            return self._stop(s, f"error rose {c.max_rises} times in a row", failed=True)
        wrong = self._monitor(s, r0)
        if wrong:
            return self._stop(s, wrong, failed=True)
        if len(s.errors) > c.max_steps:
            return self._stop(s, "maximum steps")
        if error < c.decay_below * e0:
            s.step_size *= c.decay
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
        s.command = u
        # A model trained on frame pairs h periods apart predicts h periods ahead
        # (``residuals.horizon``; None: residuals not comparable step to step).
        horizon = getattr(residuals, "horizon", 1.0)
        if c.monitor_window and horizon:
            predicted = np.asarray(residuals(u[self.joints][None]), np.float64).reshape(-1)
            s.last_residual = r0
            s.predicted_residual = r0 + (predicted - r0) / horizon
        return s

    def _monitor(self, s: ServoState, r0: np.ndarray) -> str:
        """Records how well last step's prediction matched ``r0``; returns why the model
        is wrong, or ''."""
        c = self.config
        if not c.monitor_window or s.predicted_residual is None \
                or s.predicted_residual.shape != r0.shape:  # point space: pixels change
            return ""
        s.surprise.append((float(np.linalg.norm(r0 - s.predicted_residual)),
                           float(np.linalg.norm(r0 - s.last_residual)),
                           float(np.linalg.norm(s.predicted_residual - s.last_residual))))
        if len(s.surprise) < c.monitor_window or s.errors[-1] < c.monitor_above * s.errors[0]:
            return ""
        window = np.array(s.surprise[-c.monitor_window:])
        missed, still, moved = window.sum(0)
        skill = 1.0 - missed / max(still, 1e-12)
        first_step = s.surprise[0][2]
        if moved >= c.monitor_min_motion * first_step * c.monitor_window \
                and skill < c.monitor_min_skill:
            return (f"model monitor: over the last {c.monitor_window} steps the model "
                    f"predicted the next observation no better than no motion (skill "
                    f"{skill:.2f} < {c.monitor_min_skill}): what it sees is not what it "
                    "predicts")
        return ""

    @staticmethod
    def _stop(s: ServoState, reason: str, failed: bool = False) -> ServoState:
        s.done, s.failed, s.reason = True, failed, reason
        s.command = np.zeros(NUM_JOINTS)
        return s


class BadObservation(ValueError):
    """The observation cannot be used (NaNs, no depth, no arm pixels)."""


def check_point_cloud(points: np.ndarray) -> None:
    if not np.all(np.isfinite(points)):
        raise BadObservation("the point cloud holds NaN or infinite values")
    if not np.any(points[2] > 0):
        raise BadObservation("the point cloud has no depth anywhere")


class PoseSpaceServo(LeafSystem):
    """Pose-space servo: one Gauss-Newton or backprop step per period, state in the Context.

    The servo model (``sepn_drake.control.servo_models``) turns observations into residuals; it
    names the inputs it reads in ``model.inputs``. Input ports: ``point_cloud`` ((3, H, W)
    array), ``joint_angles`` (7), ``camera_pose`` (RigidTransform X_WC; the oracle),
    ``part_image`` and ``link_poses`` (ground-truth data association for the point-space
    baselines). Output ports: ``joint_velocities`` (7, rad/s), ``pose_error`` (1), ``done``
    (1), ``failed`` (1). Set the target with ``set_target`` before simulating.
    """

    def __init__(self, model, config: ServoConfig, image_shape=(60, 80)):
        super().__init__()
        self._model = model
        self._logic = ServoLogic(config)
        self._config = config
        from pydrake.math import RigidTransform

        h, w = image_shape
        self._cloud = self.DeclareAbstractInputPort(
            "point_cloud", AbstractValue.Make(np.zeros((3, h, w), np.float32)))
        self._q = self.DeclareVectorInputPort("joint_angles", NUM_JOINTS)
        self._camera = self.DeclareAbstractInputPort("camera_pose",
                                                     AbstractValue.Make(RigidTransform()))
        self._parts = self.DeclareAbstractInputPort(
            "part_image", AbstractValue.Make(np.zeros((h, w), np.uint8)))
        self._link_poses = self.DeclareAbstractInputPort(
            "link_poses", AbstractValue.Make(np.zeros((NUM_JOINTS, 4, 4))))
        self._state = self.DeclareAbstractState(AbstractValue.Make(ServoState()))
        period = 1.0 / config.rate_hz
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort("joint_velocities", NUM_JOINTS, self._calc_command,
                                     prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareVectorOutputPort("pose_error", 1, self._calc_error,
                                     prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareVectorOutputPort("done", 1, self._calc_done,
                                     prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareVectorOutputPort("failed", 1, self._calc_failed,
                                     prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    # -- target and state access
    def set_target(self, context, target) -> None:
        """Target in the model's space (goal poses, or what ``model.target_from`` made)."""
        context.get_mutable_abstract_state(0).set_value(ServoState(target=np.asarray(target)))

    def state(self, context) -> ServoState:
        return context.get_abstract_state(0).get_value()

    # -- the step
    def _observation(self, context) -> dict:
        """Only what the model reads: rendering is lazy, the oracle never renders."""
        obs = {"joint_angles": self._q.Eval(context)}
        if "point_cloud" in self._model.inputs:
            obs["point_cloud"] = self._cloud.Eval(context)
        if "camera_pose" in self._model.inputs:
            obs["X_CW"] = self._camera.Eval(context).inverse().GetAsMatrix4()
        if "part_image" in self._model.inputs:
            obs["part_image"] = self._parts.Eval(context)
        if "link_poses" in self._model.inputs:
            obs["link_poses"] = self._link_poses.Eval(context)
        return obs

    def _update(self, context, state):
        current = context.get_abstract_state(0).get_value()
        if current.target is None:
            raise RuntimeError("PoseSpaceServo has no target: call set_target() first.")
        try:
            obs = self._observation(context)
            if "point_cloud" in obs:
                check_point_cloud(obs["point_cloud"])
            residuals = self._model.residuals(obs, current.target,
                                              self._logic.joints)
            new = self._logic.step(current, residuals, obs["joint_angles"])
        except BadObservation as e:
            new = ServoLogic._stop(dataclasses.replace(current), f"bad observation: {e}",
                                   failed=True)
        state.get_mutable_abstract_state(0).set_value(new)

    def _calc_command(self, context, output):
        output.SetFromVector(self.state(context).command)

    def _calc_error(self, context, output):
        errors = self.state(context).errors
        output.SetFromVector([errors[-1] if errors else np.nan])

    def _calc_done(self, context, output):
        output.SetFromVector([float(self.state(context).done)])

    def _calc_failed(self, context, output):
        output.SetFromVector([float(self.state(context).failed)])
