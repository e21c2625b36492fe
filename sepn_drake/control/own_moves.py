"""The finisher: the servo reads its last degrees from its own small moves (no Drake here).

Near a goal the 60x80 depth holds every joint to a fraction of a degree through a linear
map that differs from goal to goal (``docs/servoing.md``, "The finisher"). So when the
pose-space step hands over, the servo fits that map itself, where it stands:

1. each round it makes ``moves`` small moves of up to ``radius_deg`` on every controlled
   joint around a centre and keeps (the model image's depth, its own relative commanded
   position): the labels are the velocities it sent, summed, never a measured joint;
2. a ridge read-out (dual form, centred, one global scale, its weight chosen on a held-out
   half) from the images within ``window_deg`` of the centre to those positions reads the
   goal image: that is the next centre;
3. it stops once its own estimate of the remaining offset is below ``stop_deg``.

A far false minimum (w0 tens of degrees off) is told from a near one by the forward
model's residual: a linear model of the image in the moves, fitted on the first round,
explains the goal image about as well as its own samples near a goal, far worse far from
one (``far_ratio``). The recovery then visits anchors along w0 (and w1), fits the same
forward model at each, and restarts the finisher from the anchor that explains the goal
image best.
"""

import dataclasses

import numpy as np


@dataclasses.dataclass
class OwnMovesConfig:
    """The finisher and the far-stall recovery (``ServoConfig.own_moves``)."""

    # On for depth-only SE3-Pose-Nets (closed_loop.servo_config_for); false: the pose
    # step alone, as before.
    enabled: bool = False
    # Start with the finisher, the pose step skipped: the finisher measured alone
    # (scripts/evaluate.py --own-moves), never a servo's setting.
    first: bool = False
    # The pose step hands over when one of its stop rules fires (converged, maximum
    # steps, rises; not a failed observation), or when its error has made no new best for
    # stall_steps steps while below handoff_below x the initial error (0: stop rules only).
    stall_steps: int = 20
    handoff_below: float = 1.0
    # A round: this many moves, each up to radius_deg on every controlled joint around the
    # centre; the read-out fits the samples within window_deg of the centre.
    moves: int = 20
    radius_deg: float = 1.0
    window_deg: float = 2.0
    # The read-out fits the samples of the last memory_rounds rounds only: under late and
    # noisy commands the arm drifts from the summed commands, and older labels drift most.
    memory_rounds: int = 3
    rounds: int = 10
    # Periods at zero velocity after a move before its image is read (the arm settles; a
    # noisy station delivers the command a frame late).
    settle_steps: int = 2
    ridges: list[float] = dataclasses.field(
        default_factory=lambda: [1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0])
    # Done when the read-out's estimate of the remaining offset is below this (every
    # controlled joint); no round moves the centre more than max_round_step_deg.
    stop_deg: float = 0.2
    max_round_step_deg: float = 3.0
    # Periods the finisher and the recovery may use together (30 Hz: 150 s; a recovery
    # and the finisher after it took 2,400-3,100 on the development sets, and ran out).
    max_steps: int = 4500
    # Rounds before the finisher may stop on its estimate (one round's read-out can be off).
    min_rounds: int = 2
    # The far-stall recovery: fires when the forward-model residual on the goal image is
    # more than far_ratio times that on the round's own samples after the first round, or
    # more than end_ratio times where the finisher would stop: the goal image is not
    # explained where it stands.
    recover: bool = True
    far_ratio: float = 4.0
    end_ratio: float = 1.0
    # Anchors along each of anchor_joints (0-based, s0..w2; w0 then w1), spacing and
    # span (+-) in degrees; at each, anchor_moves moves of up to anchor_radius_deg.
    anchor_joints: list[int] = dataclasses.field(default_factory=lambda: [4])
    anchor_spacing_deg: list[float] = dataclasses.field(default_factory=lambda: [15.0])
    anchor_span_deg: list[float] = dataclasses.field(default_factory=lambda: [90.0])
    anchor_moves: int = 20
    anchor_radius_deg: float = 2.0
    seed: int = 0

    def validate(self) -> None:
        for name in ("moves", "rounds", "min_rounds", "memory_rounds", "anchor_moves",
                     "max_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"servo own_moves.{name} ({getattr(self, name)}) must be >= 1.")
        for name in ("radius_deg", "window_deg", "stop_deg", "max_round_step_deg",
                     "far_ratio", "end_ratio", "anchor_radius_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"servo own_moves.{name} ({getattr(self, name)}) must be > 0.")
        if self.settle_steps < 0 or self.stall_steps < 0:
            raise ValueError("servo own_moves.settle_steps and stall_steps must be >= 0.")
        if not self.ridges or min(self.ridges) <= 0:
            raise ValueError(f"servo own_moves.ridges {self.ridges} must be positive weights.")
        if not (len(self.anchor_joints) == len(self.anchor_spacing_deg)
                == len(self.anchor_span_deg)):
            raise ValueError("servo own_moves.anchor_joints, anchor_spacing_deg and "
                             "anchor_span_deg must be lists of one length (one per joint).")
        if min(self.anchor_spacing_deg, default=1.0) <= 0:
            raise ValueError("servo own_moves.anchor_spacing_deg must be > 0.")


@dataclasses.dataclass
class OwnMovesState:
    """The finisher's part of the servo's state (``ServoState.own_moves``), fixed size."""

    mode: str = "finish"  # "finish", "anchors", "final"
    rel: np.ndarray = None  # (J,) rad: the commands sent since the hand-over, summed
    target: np.ndarray = None  # (J,) rad: where the current move goes
    centre: np.ndarray = None  # (J,) rad: the round's (or anchor's) centre
    settle_left: int = 0
    sample_pending: bool = False
    X: np.ndarray = None  # (capacity, pixels) float32: the kept images' depth
    Y: np.ndarray = None  # (capacity, J) float64: their relative commanded positions
    R: np.ndarray = None  # (capacity,) int: the round each was taken in
    n: int = 0  # samples kept (a ring over capacity)
    moves_left: int = 0
    draws: int = 0  # moves drawn so far (each its own seeded draw)
    steps: int = 0  # periods used
    rounds: int = 0
    # The far-stall test (first round) and the recovery's anchors.
    far_ratio: float = float("nan")  # after the first round
    end_ratio: float = float("nan")  # after the latest round
    recovered: bool = False
    anchors: np.ndarray = None  # (A, J) rad
    anchor_scores: np.ndarray = None  # (A,)
    anchor_index: int = 0
    anchor_stage: int = 0  # which of anchor_joints
    estimate_deg: float = float("nan")  # the last read-out's remaining offset, max over joints
    # The pose source's poses where the finisher started: the keep-out check predicts the
    # links from them (None without keep-out boxes).
    poses: np.ndarray = None


def _ridge(X: np.ndarray, Y: np.ndarray, ridge: float, scale: float):
    """The ridge read-out fitted on (X, Y) in dual form, centred: a function of images."""
    x_mean, y_mean = X.mean(0), Y.mean(0)
    Xc = X - x_mean
    alpha = np.linalg.solve(Xc @ Xc.T / scale + ridge * np.eye(len(X)), Y - y_mean)
    return lambda x: y_mean + ((np.atleast_2d(x) - x_mean) @ Xc.T / scale) @ alpha


def ridge_readout(X: np.ndarray, Y: np.ndarray, x_goal: np.ndarray, ridges) -> np.ndarray:
    """Where the ridge read-out fitted on images X (n, P) and positions Y (n, J) puts the
    goal image x_goal (P,): dual form (an n x n solve), centred, the kernel scaled to unit
    mean diagonal; its weight the best of ``ridges`` on a held-out half (even rows fit,
    odd rows test), then refitted on all."""
    X = np.asarray(X, np.float64)
    scale = max(float(np.mean(np.sum((X - X.mean(0)) ** 2, axis=1))), 1e-30)
    best, best_error = ridges[0], np.inf
    fit, test = slice(0, None, 2), slice(1, None, 2)
    if len(X) >= 6:
        for ridge in ridges:
            predict = _ridge(X[fit], Y[fit], ridge, scale)
            error = float(np.sum((predict(X[test]) - Y[test]) ** 2))
            if error < best_error:
                best, best_error = ridge, error
    return _ridge(X, Y, best, scale)(x_goal)[0]


def forward_residuals(X: np.ndarray, D: np.ndarray, x_goal: np.ndarray) -> tuple:
    """A linear model of the image in the moves, x = x0 + J d, fitted by least squares on
    images X (n, P) at offsets D (n, J): (the mean absolute residual of the goal image at
    its best offset, that of the samples themselves)."""
    X = np.asarray(X, np.float64)
    A = np.hstack([np.ones((len(D), 1)), D])
    B, *_ = np.linalg.lstsq(A, X, rcond=None)
    own = float(np.mean(np.abs(X - A @ B)))
    dq, *_ = np.linalg.lstsq(B[1:].T, np.asarray(x_goal, np.float64) - B[0], rcond=None)
    goal = float(np.mean(np.abs(x_goal - B[0] - dq @ B[1:])))
    return goal, own


class OwnMovesLogic:
    """One period of the finisher: ``step(state, images)`` -> (state, the controlled
    joints' velocities (rad/s), done, reason); ``images()`` gives (the model image's depth,
    the goal image's), flattened, and is called only in the periods that read them (a
    moving or settling period renders nothing)."""

    def __init__(self, config: OwnMovesConfig, joints, u_max: float, rate_hz: float):
        config.validate()
        self.config, self.joints = config, np.asarray(joints)
        self._allowed = None  # the keep-out check of the step in progress (step sets it)
        self.u_max, self.dt = u_max, 1.0 / rate_hz
        # A round's samples, the recovery's anchor samples and the arrival at each centre.
        self.capacity = max(config.memory_rounds * (config.moves + 2), config.anchor_moves + 1)
        self.anchor_axes = []
        for joint in config.anchor_joints:
            if joint not in set(self.joints.tolist()):
                raise ValueError(f"servo own_moves.anchor_joints: joint {joint} is not "
                                 f"controlled ({self.joints.tolist()}).")
            self.anchor_axes.append(int(np.flatnonzero(self.joints == joint)[0]))

    def start(self, pixels: int) -> OwnMovesState:
        """The state at the hand-over: the first round about where the arm stands."""
        J = len(self.joints)
        s = OwnMovesState(rel=np.zeros(J), target=np.zeros(J), centre=np.zeros(J),
                          X=np.zeros((self.capacity, pixels), np.float32),
                          Y=np.zeros((self.capacity, J)), R=np.zeros(self.capacity, int),
                          sample_pending=True,
                          moves_left=self.config.moves,
                          settle_left=self.config.settle_steps)  # the last step's move ends
        return s

    def step(self, state: OwnMovesState, images, allowed=None) -> tuple:
        """``allowed(offsets)``: for (B, J) offsets from where the finisher started (rad), a
        (B,) mask of the ones that keep clear of the keep-out boxes (None: all are)."""
        c = self.config
        self._allowed = allowed
        s = dataclasses.replace(state, rel=state.rel.copy(), target=state.target.copy(),
                                centre=state.centre.copy())
        s.steps += 1
        zero = np.zeros(len(self.joints))
        if s.steps > c.max_steps:
            return s, zero, True, "own moves: out of steps"
        delta = s.target - s.rel
        if np.max(np.abs(delta)) > 1e-12:  # moving: at most u_max on each joint
            u = np.clip(delta / self.dt, -self.u_max, self.u_max)
            s.rel = s.rel + u * self.dt
            if np.max(np.abs(s.target - s.rel)) < 1e-12:
                s.rel = s.target.copy()
            s.settle_left = c.settle_steps
            return s, u, False, ""
        if s.settle_left > 0:
            s.settle_left -= 1
            return s, zero, False, ""
        if s.mode == "final":
            return s, zero, True, f"own moves: finished ({s.estimate_deg:.2f} deg estimated)"
        image, goal = images()
        if s.sample_pending:
            self._keep(s, image)
        return self._next(s, np.asarray(goal, np.float64)), zero, False, ""

    def _keep(self, s: OwnMovesState, image) -> None:
        i = s.n % self.capacity
        s.X, s.Y, s.R = s.X.copy(), s.Y.copy(), s.R.copy()
        s.X[i], s.Y[i], s.R[i] = image, s.rel, s.rounds
        s.n += 1
        s.sample_pending = False

    def _samples(self, s: OwnMovesState, radius_deg: float) -> tuple:
        """The kept samples of the last memory_rounds rounds within ``radius_deg`` (every
        joint) of the centre."""
        n = min(s.n, self.capacity)
        X, Y = s.X[:n], s.Y[:n]
        near = (np.max(np.abs(Y - s.centre), axis=1) <= np.radians(radius_deg) + 1e-9) \
            & (s.R[:n] > s.rounds - self.config.memory_rounds)
        return X[near], Y[near]

    def _clear(self, targets: np.ndarray) -> np.ndarray:
        """Which of the (B, J) targets keep clear of the keep-out boxes."""
        if self._allowed is None:
            return np.ones(len(targets), bool)
        return np.asarray(self._allowed(np.asarray(targets)), bool)

    def _move(self, s: OwnMovesState, radius_deg: float) -> None:
        """The next sample's move: the first of a few draws that keeps clear of the
        keep-out boxes (the centre again where none does)."""
        rng = np.random.default_rng([self.config.seed, s.draws])
        s.draws += 1
        r = np.radians(radius_deg)
        draws = s.centre + rng.uniform(-r, r, (8, len(self.joints)))
        clear = np.flatnonzero(self._clear(draws))
        s.target = draws[clear[0]] if len(clear) else s.centre.copy()
        s.sample_pending = True
        s.moves_left -= 1

    def _next(self, s: OwnMovesState, goal) -> OwnMovesState:
        c = self.config
        if s.mode == "anchors":
            return self._next_anchor(s, goal)
        if s.moves_left > 0:
            self._move(s, c.radius_deg)
            return s
        X, Y = self._samples(s, c.window_deg)
        s.rounds += 1
        goal_residual, own = forward_residuals(X, Y - s.centre, goal)
        s.end_ratio = goal_residual / max(own, 1e-12)
        if s.rounds == 1:
            s.far_ratio = s.end_ratio
        far = c.recover and not s.recovered
        if far and s.rounds == 1 and s.far_ratio > c.far_ratio:
            return self._start_anchors(s, 0)
        estimate = ridge_readout(X, Y, goal, c.ridges)
        step = estimate - s.centre
        s.estimate_deg = float(np.degrees(np.max(np.abs(step))))
        limit = np.radians(c.max_round_step_deg)
        stopping = (s.estimate_deg < c.stop_deg and s.rounds >= c.min_rounds) \
            or s.rounds >= c.rounds
        if stopping and far and s.end_ratio > c.end_ratio:
            return self._start_anchors(s, 0)
        target = s.centre + np.clip(step, -limit, limit)
        if not self._clear(target[None])[0]:  # the estimate lies in a keep-out box: stay
            stopping, target = True, s.centre.copy()
        if stopping:
            s.mode, s.target = "final", target
            s.sample_pending = False
            return s
        s.centre = target
        s.target, s.sample_pending, s.moves_left = s.centre.copy(), True, c.moves
        return s

    def _start_anchors(self, s: OwnMovesState, stage: int) -> OwnMovesState:
        """Anchors along anchor_joints[stage] about the centre, visited from one end."""
        c = self.config
        spacing, span = np.radians(c.anchor_spacing_deg[stage]), \
            np.radians(c.anchor_span_deg[stage])
        offsets = np.arange(-np.floor(span / spacing), np.floor(span / spacing) + 1) * spacing
        anchors = np.repeat(s.centre[None], len(offsets), 0)
        anchors[:, self.anchor_axes[stage]] += offsets
        # The anchors reached from the centre without entering a keep-out box (the path
        # checked every quarter of a spacing): those beyond a blocked one are dropped too.
        path = np.linspace(0.0, 1.0, 4 * len(offsets) + 1)[:, None]
        reach = []
        for side in (np.flatnonzero(offsets < 0)[::-1], np.flatnonzero(offsets > 0)):
            for i in side:
                line = s.centre + path * (anchors[i] - s.centre)
                if not self._clear(line).all():
                    break
                reach.append(i)
        reach = sorted([*reach, int(np.flatnonzero(offsets == 0)[0])])
        anchors = anchors[reach]
        s.mode, s.anchors, s.anchor_stage, s.anchor_index = "anchors", anchors, stage, 0
        s.anchor_scores = np.full(len(anchors), np.inf)
        return self._at_anchor(s)

    def _at_anchor(self, s: OwnMovesState) -> OwnMovesState:
        s.centre = s.anchors[s.anchor_index].copy()
        s.target, s.sample_pending = s.centre.copy(), True
        s.moves_left, s.n = self.config.anchor_moves, 0
        return s

    def _next_anchor(self, s: OwnMovesState, goal) -> OwnMovesState:
        c = self.config
        if s.moves_left > 0:
            self._move(s, c.anchor_radius_deg)
            return s
        X, Y = self._samples(s, c.anchor_radius_deg)
        s.anchor_scores = s.anchor_scores.copy()
        s.anchor_scores[s.anchor_index] = forward_residuals(X, Y - s.centre, goal)[0]
        s.anchor_index += 1
        if s.anchor_index < len(s.anchors):
            return self._at_anchor(s)
        best = int(np.argmin(s.anchor_scores))
        s.centre = s.anchors[best].copy()
        if s.anchor_stage + 1 < len(c.anchor_joints):
            return self._start_anchors(s, s.anchor_stage + 1)
        # The finisher from the best anchor, its rounds counted afresh.
        s.mode, s.recovered, s.rounds, s.n = "finish", True, 0, 0
        s.target, s.sample_pending, s.moves_left = s.centre.copy(), True, c.moves
        return s

    @staticmethod
    def record(s: OwnMovesState | None) -> dict:
        """What a run's record says of the finisher."""
        if s is None:
            return {"own_moves_fired": False}
        return {"own_moves_fired": True, "own_moves_steps": s.steps,
                "own_moves_rounds": s.rounds, "own_moves_samples": s.draws,
                "own_moves_far_ratio": s.far_ratio, "own_moves_end_ratio": s.end_ratio,
                "own_moves_recovered": s.recovered,
                "own_moves_estimate_deg": s.estimate_deg}
