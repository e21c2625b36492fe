"""Algorithm 1's loop without Drake: ``ServoLogic`` holds the bookkeeping (step size and
its decay, stop rules, thresholds relative to the task's initial error, the model monitor)
in a ``ServoState`` of fixed size, the run's history recorded outside it
(``closed_loop.ServoRun``); ``MPCLogic`` is the same loop with PoseMPC's planner for its
command (``mpc``). A residual function r(U) (``servo_models``) predicts, for a batch of
controls, the prediction one period ahead minus the goal; the step maths is ``steps``'.
"""

import dataclasses
import time

import numpy as np

from ..config import NUM_JOINTS
from . import monitor
from .mpc import PlanCost, Rollouts, gauss_newton_metric, gauss_newton_plan, ilqr, mppi
from .servo_config import ServoConfig
from .steps import backprop_step, error_of, finite_difference_jacobian, gauss_newton_step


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
    # last monitor.window (oldest first) and the first record's predicted motion (monitor.py).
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
    # The pose step's best error so far and the step it came (the hand-over's stall rule).
    best_error: float = float("inf")
    best_at: int = 0
    # The finisher's state once the pose step has handed over (own_moves), else None.
    own_moves: object = None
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
        if error < s.best_error:
            s.best_error, s.best_at = error, s.iterations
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
        monitor.predict(c.monitor, s, r0, residuals, s.command[self.joints])
        return s

    def _stop_rule(self, s: ServoState, r0: np.ndarray) -> tuple | None:
        """(reason, failed) when a stop rule fires on this step's error, else None."""
        c = self.config.stop
        e0 = s.first_error
        if e0 < c.min_initial_error:
            return ("initial error too small: the model does not distinguish start and "
                    "goal", True)
        if s.iterations > 1 and s.error < c.below * e0:
            return "converged", False
        if s.rises >= c.max_rises:
            return f"error rose {c.max_rises} times in a row", True
        wrong = monitor.check(self.config.monitor, s, r0)
        if wrong:
            return wrong, True
        if s.iterations > c.max_steps:
            return "maximum steps", False
        own = self.config.own_moves
        if own.enabled and own.stall_steps and s.iterations - s.best_at >= own.stall_steps \
                and s.error < own.handoff_below * e0:
            return f"stalled ({own.stall_steps} steps without a new best error)", False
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

    # The stop rules after which the finisher takes over (own_moves): the pose step has done
    # what it can; a broken observation or a collapsed pose space is no hand-over.
    HANDS_OVER = ("converged", "maximum steps", "error rose", "stalled")

    @classmethod
    def hands_over(cls, s: ServoState) -> bool:
        return s.done and s.reason.startswith(cls.HANDS_OVER)

    @staticmethod
    def stop(s: ServoState, reason: str, failed: bool = False) -> ServoState:
        return dataclasses.replace(s, done=True, failed=failed, reason=reason,
                                   command=np.zeros(NUM_JOINTS))


class MPCLogic(ServoLogic):
    """``ServoLogic`` with a planner for its command: its stop rules, thresholds, step
    count and model monitor are the servo's. The plan is kept in ``ServoState.plan``."""

    def __init__(self, config: ServoConfig, transition):
        super().__init__(config)
        self._rollouts = Rollouts(transition, self.joints, config.mpc.step)

    def _command(self, s: ServoState, r0, J, gradient, residuals) -> np.ndarray:
        # The servo's step-size decay near the goal limits the plan's speed as it limits
        # Gauss-Newton's: the arm follows its command with a lag, and a plan that reaches
        # the goal in one period (Gauss-Newton's own step) then overshoots (measured: the
        # error wandered at 1e-3 e0 for 130 steps on a development keep-out task).
        c = dataclasses.replace(self.config, u_max=self.config.u_max * s.step_size)
        # Gauss-Newton's one-period step says how far the goal is; its plan seeds the planner.
        gn = gauss_newton_step(r0, J, c.damping)
        # Gauss-Newton's plan: the first plan, and one of MPPI's seeds (iLQR starts from the
        # last plan alone).
        gn_plan = gauss_newton_plan(self._rollouts, residuals.poses, residuals.goal, c) \
            if s.plan is None or c.mpc.planner == "mppi" else None
        if s.plan is None:
            plan = gn_plan
        else:  # last period's plan, one period on (1 / mpc.step of a planned step)
            plan = s.plan + (np.concatenate([s.plan[1:], s.plan[-1:]]) - s.plan) / c.mpc.step
        previous = s.command[self.joints]
        near = s.error < c.decay_below * s.first_error
        joint_metric = c.mpc.cost == "joint" or (c.mpc.cost == "auto" and near)
        metric = gauss_newton_metric(J, c.damping) if joint_metric else None
        cost = PlanCost(c, residuals.goal, previous, residuals.poses, metric)
        if c.mpc.planner == "mppi":
            sigma = c.mpc.noise * min(c.u_max, float(np.linalg.norm(gn)))
            rng = np.random.default_rng([c.mpc.seed, s.iterations])
            seeds = np.stack([plan, gn_plan, np.zeros_like(plan)])
            plan = mppi(self._rollouts, residuals.poses, cost, plan, seeds, c, sigma, rng)
        else:
            plan = ilqr(self._rollouts, residuals.poses, cost, plan, c)
        s.plan = plan
        u = np.zeros(NUM_JOINTS)
        u[self.joints] = plan[0]
        return u


class PoseProblem:
    """The residual function r(U) with the poses and goal it was formed from: what a
    planner needs beyond one step."""

    def __init__(self, residuals, poses, goal):
        self.residuals, self.poses, self.goal = residuals, poses, goal
        self.horizon = getattr(residuals, "horizon", 1.0)

    def __call__(self, U):
        return self.residuals(U)
