"""PoseMPC: receding-horizon planning over the learned (or true) transition, in pose space.

The paper's future work: "long-term planning using model based techniques such as iterative
LQG to leverage the full strength of the latent pose space". Every servo period the planner
plans ``mpc.horizon`` periods of controls by rolling the transition forward in batch, and
commands the plan's first control; the rest warm-starts the next period's plan.

- ``PlanCost``: the cost of a batch of pose trajectories and control sequences: the pose
  error at each planned step (over the current error, so the weights mean the same in
  every pose space and at every distance to the goal), the control's change from step to
  step (smoothness) and keep-out boxes on the poses' origins;
- ``mppi``: sampling (model-predictive path integral), every rollout of an iteration in one
  batched transition call per planned step;
- ``ilqr``: iterative LQR, linearisations by finite differences through the transition (one
  batched call for every step of the horizon), the line search's rollouts batched;
- the planner's settings: ``ServoConfig.mpc`` (``servo_config.MPCConfig``).

No Drake and no servo state in here: ``servo_logic.MPCLogic`` (``ServoLogic`` with the
planner for its command) and ``controller.PoseMPC`` (the LeafSystem) use these.

Controls are limited to ``u_max`` per joint (``mpc.velocity_limit: joint``) or in norm
(``norm``, Gauss-Newton's rule), and in how much each joint's command changes from one
period to the next (``mpc.max_accel``): every plan the planners roll out is feasible.
"""

import numpy as np

from ..config import NUM_JOINTS
from .servo_config import ServoConfig
from .steps import finite_difference_jacobian, gauss_newton_step

# MPPI's noise is correlated from step to step (an AR(1) process with this coefficient), so
# that its rollouts are smooth motions rather than jitter that the smoothness cost rejects.
NOISE_CORRELATION = 0.8
# iLQR's line search: the step fractions tried, in one batched rollout (0: keep the plan).
LINE_SEARCH = (1.0, 0.5, 0.25, 0.1, 0.0)
# iLQR's value-function regularisation (Tassa et al. 2012), x the largest diagonal entry of
# V_zz: without it the pose space's redundant directions (K x 12 entries for 7 joints) give
# feedback gains that blow the line search's rollouts up (measured: every step fraction
# costlier than the plan; 1e-3 and above keep them stable).
REGULARISATION = 1e-3


def limit_controls(U: np.ndarray, u_max: float, mode: str) -> np.ndarray:
    """Each control vector (last axis) scaled down to fit the velocity limit: every joint
    within u_max ("joint") or the norm within u_max ("norm")."""
    U = np.asarray(U, float)
    size = np.abs(U).max(-1, keepdims=True) if mode == "joint" \
        else np.linalg.norm(U, axis=-1, keepdims=True)
    return U * np.minimum(1.0, u_max / np.maximum(size, 1e-300))


def project_controls(U: np.ndarray, u_max: float, mode: str) -> np.ndarray:
    """The nearest controls within the velocity limit: clipped per joint ("joint") or
    scaled ("norm"). iLQR's forward pass projects: scaling a whole vector because one joint
    is at its limit would undo the step on every other joint."""
    if mode == "joint":
        return np.clip(U, -u_max, u_max)
    return limit_controls(U, u_max, mode)


def feasible_plans(U: np.ndarray, previous, config: ServoConfig, first: int = 0) -> np.ndarray:
    """Control sequences (B, H, n) made feasible step by step: each control within
    mpc.max_accel / rate_hz of the one before (the first of ``previous``, the last
    command) on every joint, then within the velocity limit (projected). Both sets are
    convex: an average of feasible plans (MPPI's) is feasible. ``first``: the plan's step
    that U[:, 0] is."""
    c = config
    change = c.mpc.max_accel / c.rate_hz
    out = np.empty_like(np.asarray(U, float))
    last = np.broadcast_to(np.asarray(previous, float), out[:, 0].shape)
    for t in range(out.shape[1]):
        # The first control follows the last command by one period; the others are
        # mpc.step periods apart.
        most = change if t + first == 0 else change * c.mpc.step
        u = np.clip(U[:, t], last - most, last + most)
        out[:, t] = last = project_controls(u, c.u_max, c.mpc.velocity_limit)
    return out


def box_depth(points: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """How deep each point (..., 3) is inside each box (nb, 6) grown by ``margin``: (...,
    nb), positive inside (the distance to the nearest face), negative outside."""
    p = np.asarray(points)[..., None, :]
    lo, hi = boxes[:, :3] - margin, boxes[:, 3:] + margin
    return np.minimum(p - lo, hi - p).min(-1)


class PlanCost:
    """The cost of planned trajectories, batched: poses X (B, H, K, 3, 4) after each of the
    controls U (B, H, n). ``goal`` (K, 3, 4); ``previous``: the control commanded last
    period (n,), where the smoothness term starts; ``start``: the current poses.

    The pose error of a planned step is |M (x - goal)|^2 over |M (x_now - goal)|^2:
    ``metric`` M (n, K * 12) maps a residual to the joint motion that Gauss-Newton says
    cancels it (``gauss_newton_metric``), so every joint's error counts alike, as in
    Gauss-Newton's step; None: the plain mean square (the wrist roll, which moves the
    poses least, then comes last: measured, it ended 1.5-2 degrees off on far tasks)."""

    def __init__(self, config: ServoConfig, goal, previous, start, metric=None):
        c = config
        self.metric = metric
        residual = (np.asarray(start, float) - goal).reshape(-1)
        reference = np.mean(np.square(residual if metric is None else metric @ residual))
        # Keep-out is checked at every period between the planned steps too (mpc.step > 1),
        # from ``start`` (the current poses): a link must not jump a box.
        self.start = np.asarray(start, float)[:, :3, 3]
        self.substeps = c.mpc.step
        self.goal = np.asarray(goal, float)
        self.reference = max(float(reference), 1e-300)
        self.previous = np.asarray(previous, float)
        self.weights = np.ones(c.mpc.horizon)
        self.weights[-1] += c.mpc.terminal
        self.smoothness = c.mpc.smoothness / c.u_max**2
        self.boxes = np.asarray(c.keepout_boxes, float).reshape(-1, 6)
        self.margin, self.keepout = c.mpc.keepout_margin, c.mpc.keepout_weight

    def __call__(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        residual = (X - self.goal).reshape(*X.shape[:2], -1)
        if self.metric is not None:
            residual = residual @ self.metric.T
        tracking = np.mean(np.square(residual), axis=-1) / self.reference
        steps = np.diff(np.concatenate([np.broadcast_to(self.previous, U[:, :1].shape), U],
                                       1), axis=1)
        cost = tracking @ self.weights + self.smoothness * np.square(steps).sum((1, 2))
        if len(self.boxes):
            origins = X[..., :3, 3]
            if self.substeps > 1:
                before = np.concatenate([np.broadcast_to(self.start, origins[:, :1].shape),
                                         origins[:, :-1]], 1)
                f = np.arange(1, self.substeps + 1)[:, None, None, None, None] / self.substeps
                origins = before + f * (origins - before)  # (substeps, B, H, K, 3)
                origins = np.moveaxis(origins, 0, 2).reshape(len(X), -1, *origins.shape[-2:])
            depth = box_depth(origins, self.boxes, self.margin)
            cost += self.keepout * np.square(np.maximum(depth, 0) / self.margin).sum((1, 2, 3))
        return cost

    def state_derivatives(self, x: np.ndarray, t: int) -> tuple:
        """Gradient and Gauss-Newton Hessian of step t's pose terms at the flattened poses
        x (K * 12,): (g (nx,), H (nx, nx)). Keep-out at the planned step itself only (iLQR
        does not see the periods in between that ``__call__`` checks)."""
        goal = self.goal.reshape(-1)
        if self.metric is None:
            a = self.weights[t] / (goal.size * self.reference)
            g, H = 2 * a * (x - goal), 2 * a * np.eye(x.size)
        else:
            M = self.metric
            a = self.weights[t] / (len(M) * self.reference)
            g, H = 2 * a * M.T @ (M @ (x - goal)), 2 * a * M.T @ M
        if len(self.boxes):
            p = x.reshape(-1, 3, 4)[:, :, 3]  # the origins (K, 3)
            lo, hi = self.boxes[:, :3] - self.margin, self.boxes[:, 3:] + self.margin
            for k, b in zip(*np.nonzero(box_depth(p, self.boxes, self.margin) > 0),
                            strict=True):
                # The nearest face: d = s (p_axis - face), s = +1 from below, -1 from above.
                below, above = p[k] - lo[b], hi[b] - p[k]
                axis = int(np.argmin(np.minimum(below, above)))
                s = 1.0 if below[axis] < above[axis] else -1.0
                d = min(below[axis], above[axis])
                i = k * 12 + axis * 4 + 3
                g[i] += 2 * self.keepout * d * s / self.margin**2
                H[i, i] += 2 * self.keepout / self.margin**2
        return g, H


def gauss_newton_metric(J: np.ndarray, damping: float) -> np.ndarray:
    """M (n, m) = (J J^T + damping I)^-1 J: minus Gauss-Newton's step for a residual r is
    M r (``steps.gauss_newton_step``), the joint motion that cancels r."""
    return np.linalg.solve(J @ J.T + damping * np.eye(len(J)), J)


class Rollouts:
    """The transition's batch step over the controlled joints: poses (B, K, 3, 4), or
    (K, 3, 4) for the same poses under every control, and controls (B, n) -> the poses
    ``periods`` periods later (``rollout`` of a ``LearnedTransition``, in NumPy, or of a
    ``KinematicTransition``)."""

    def __init__(self, transition, joints, periods: int = 1):
        self._transition = transition
        self.joints = np.asarray(joints)
        self.periods = periods

    def step(self, poses, controls) -> np.ndarray:
        full = np.zeros((len(controls), NUM_JOINTS))
        full[:, self.joints] = controls
        return self._transition.rollout(poses, full, self.periods)

    def trajectories(self, poses, U) -> np.ndarray:
        """X (B, H, K, 3, 4): the poses after each control of the sequences U (B, H, n),
        from the same poses (K, 3, 4): one batched call per planned step (a learned
        transition's ``trajectories``: the controls' share of the net for all at once)."""
        B, H = U.shape[:2]
        x = np.asarray(poses, float)  # every rollout's first step from the same poses
        if hasattr(self._transition, "trajectories"):
            full = np.zeros((B, H, NUM_JOINTS))
            full[..., self.joints] = U
            return self._transition.trajectories(x, full, self.periods)
        X = np.empty((B, H, *np.shape(poses)))
        for t in range(H):
            x = X[:, t] = self.step(x, U[:, t])
        return X


def gauss_newton_plan(rollouts: Rollouts, poses, goal, config: ServoConfig) -> np.ndarray:
    """(H, n): Gauss-Newton's controls over the horizon, as the servo would command them
    (each from a finite-difference Jacobian, ONE batched call per step) but scaled to the
    planner's velocity limit: the plan a planner starts from and has to beat."""
    c = config
    n = len(rollouts.joints)
    x = np.asarray(poses, float)
    plan = np.empty((c.mpc.horizon, n))

    def residuals(U):
        return rollouts.step(x, U) - goal

    for t in range(c.mpc.horizon):
        r0, J = finite_difference_jacobian(residuals, n, c.fd_eps)
        plan[t] = limit_controls(gauss_newton_step(r0, J, c.damping), c.u_max,
                                 c.mpc.velocity_limit)
        if t + 1 < c.mpc.horizon:  # where the next step starts (none after the last)
            x = rollouts.step(x[None], plan[t][None])[0]
    return plan


def mppi(rollouts: Rollouts, poses, cost: PlanCost, plan, seeds, config: ServoConfig,
         sigma: float, rng) -> np.ndarray:
    """MPPI: ``mpc.iterations`` times, ``mpc.samples`` noisy copies of ``plan`` (H, n),
    rolled out in batch and averaged with weights exp(-cost / temperature); ``seeds``
    (S, H, n) replace the first noisy rollouts (the last plan, Gauss-Newton's...). The
    result is the average or the best rollout, whichever costs less: an average of noisy
    rollouts blurs the controls that change the cost least (the wrist roll)."""
    c = config
    N = c.mpc.samples
    best, best_cost = plan, np.inf
    for _ in range(c.mpc.iterations):
        white = rng.standard_normal((N, *plan.shape))
        noise = np.empty_like(white)
        noise[:, 0] = white[:, 0]
        for t in range(1, len(plan)):
            noise[:, t] = (NOISE_CORRELATION * noise[:, t - 1]
                           + np.sqrt(1 - NOISE_CORRELATION**2) * white[:, t])
        U = plan + sigma * noise
        U[:len(seeds)] = seeds
        U = feasible_plans(U, cost.previous, c)
        S = cost(rollouts.trajectories(poses, U), U)
        if S.min() < best_cost:
            best, best_cost = U[np.argmin(S)], S.min()
        temperature = c.mpc.temperature * max(np.median(S) - S.min(), 1e-12)
        w = np.exp(-(S - S.min()) / temperature)
        plan = np.tensordot(w / w.sum(), U, 1)
        seeds = plan[None]
    average = cost(rollouts.trajectories(poses, plan[None]), plan[None])[0]
    return plan if average <= best_cost else best


def _linearise(rollouts: Rollouts, X0: np.ndarray, U: np.ndarray, eps: float) -> tuple:
    """f_x (H, nx, nx) and f_u (H, nx, n) of the step at each (x_t, u_t) of a trajectory
    (X0: the poses before each control, (H, K, 3, 4)), by forward differences from ONE
    batched call."""
    H, n = U.shape
    shape = X0.shape[1:]
    nx = int(np.prod(shape))
    x = X0.reshape(H, 1, nx)
    dx = np.concatenate([np.zeros((1, nx)), eps * np.eye(nx), np.zeros((n, nx))])
    du = np.concatenate([np.zeros((1 + nx, n)), eps * np.eye(n)])
    poses = (x + dx).reshape(-1, *shape)
    controls = (U[:, None] + du).reshape(-1, n)
    y = rollouts.step(poses, controls).reshape(H, 1 + nx + n, nx)
    J = (y[:, 1:] - y[:, :1]) / eps
    return np.swapaxes(J[:, :nx], 1, 2), np.swapaxes(J[:, nx:], 1, 2)


def ilqr(rollouts: Rollouts, poses, cost: PlanCost, plan, config: ServoConfig) -> np.ndarray:
    """iLQR from ``plan`` (H, n), ``mpc.iterations`` times: finite-difference
    linearisations, a backward Riccati pass on the state [poses, last control] (the
    smoothness term couples consecutive controls), a batched line search."""
    c = config
    H, n = plan.shape
    nx = int(np.prod(np.shape(poses)))
    nz = nx + n
    lam = cost.smoothness
    X = rollouts.trajectories(poses, plan[None])[0]
    for _ in range(c.mpc.iterations):
        before = np.concatenate([np.asarray(poses, float)[None], X[:-1]])
        fx, fu = _linearise(rollouts, before, plan, c.fd_eps)
        # z_t = [x_t, u_{t-1}]; z_{t+1} = [f(x_t, u_t), u_t].
        Vz, Vzz = np.zeros(nz), np.zeros((nz, nz))
        Vz[:nx], Vzz[:nx, :nx] = cost.state_derivatives(X[-1].reshape(-1), H - 1)
        k_ff, K_fb = np.zeros((H, n)), np.zeros((H, n, nz))
        for t in range(H - 1, -1, -1):
            A = np.zeros((nz, nz))
            A[:nx, :nx] = fx[t]
            B = np.vstack([fu[t], np.eye(n)])
            previous = cost.previous if t == 0 else plan[t - 1]
            du = plan[t] - previous
            # Smoothness lam ||u_t - u_{t-1}||^2: derivatives in u_t and in z's u_{t-1}.
            lz, lzz = np.zeros(nz), np.zeros((nz, nz))
            lz[nx:], lzz[nx:, nx:] = -2 * lam * du, 2 * lam * np.eye(n)
            if t > 0:  # x_t's pose terms (x_0 is where the arm is: a constant)
                lz[:nx], lzz[:nx, :nx] = cost.state_derivatives(before[t].reshape(-1), t - 1)
            lu, luu = 2 * lam * du, 2 * lam * np.eye(n)
            luz = np.zeros((n, nz))
            luz[:, nx:] = -2 * lam * np.eye(n)
            Qz, Qu = lz + A.T @ Vz, lu + B.T @ Vz
            Qzz = lzz + A.T @ Vzz @ A
            Vreg = Vzz + REGULARISATION * np.abs(np.diag(Vzz)).max() * np.eye(nz)
            Quu, Quz = luu + B.T @ Vreg @ B + 1e-9 * np.eye(n), luz + B.T @ Vreg @ A
            # Box-DDP's clamping: a joint at its limit that the step would push further out
            # is held there (no feedforward, no feedback); the others solve the rest.
            free = np.ones(n, bool)
            if c.mpc.velocity_limit == "joint":
                free = ~((np.abs(plan[t]) >= c.u_max - 1e-9) & (Qu * plan[t] < 0))
            k_ff[t], K_fb[t] = 0.0, 0.0
            if free.any():
                Qff = Quu[np.ix_(free, free)]
                k_ff[t, free] = -np.linalg.solve(Qff, Qu[free])
                K_fb[t, free] = -np.linalg.solve(Qff, Quz[free])
            Vz = Qz + K_fb[t].T @ Quu @ k_ff[t] + K_fb[t].T @ Qu + Quz.T @ k_ff[t]
            Vzz = Qzz + K_fb[t].T @ Quu @ K_fb[t] + K_fb[t].T @ Quz + Quz.T @ K_fb[t]
            Vzz = 0.5 * (Vzz + Vzz.T)
        # The line search: every step fraction rolled out together.
        alphas = np.asarray(LINE_SEARCH)[:, None]
        x = np.broadcast_to(np.asarray(poses, float), (len(alphas), *np.shape(poses)))
        last = np.broadcast_to(cost.previous, (len(alphas), n))
        U = np.empty((len(alphas), H, n))
        Xs = np.empty((len(alphas), *X.shape))
        for t in range(H):
            z = np.concatenate([x.reshape(len(alphas), -1), last], 1)
            z_nominal = np.concatenate([before[t].reshape(-1),
                                        cost.previous if t == 0 else plan[t - 1]])
            u = plan[t] + alphas * k_ff[t] + (z - z_nominal) @ K_fb[t].T
            U[:, t] = last = feasible_plans(u[:, None], last, c, t)[:, 0]
            x = Xs[:, t] = rollouts.step(x, last)
        best = int(np.argmin(cost(Xs, U)))
        plan, X = U[best], Xs[best]
    return plan
