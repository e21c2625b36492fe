"""Pushing the box: a Cartesian follower for the gripper, the push primitive it executes,
and ``ScriptedPush``, the hand-written push controller (a Drake LeafSystem).

A push is ``object_scene.push_waypoints``'s: come down onto the pre-contact point beside
the box, push along a direction, back off and lift. ``PushExecutor`` runs one push after
another, each chosen by a planner from the box's pose once the hand is clear of it:
``ScriptedPush``'s planner aims straight pushes along the line from the box to its goal
(``straight_push_planner``); the oracle (``experiments.push_oracle``) plans by simulating
the plant. The same executor makes the pushes of the push tasks
(``experiments.push_tasks``), so that a task's goal is what these pushes reach.

The follower steers the ``right_gripper`` frame (its z axis along the fingers) with a
damped least-squares step on the frame's position and orientation: fingers down, the
finger pair (the frame's y axis) along the line the box's pushed side should end on, since
the side turns flush with the pair as it is pushed. The arm's one redundant direction is
pulled toward the data's sampling centre, joint speeds are limited and the joint limits
kept.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem

from ..config import NUM_JOINTS, RIGHT_ARM_JOINTS, ObjectConfig
from ..sim.object_scene import PUSH_CLEARANCE, planar_error, push_waypoints

HAND_FRAME = "right_gripper"
# Success of a push task (experiments.push_loop): the box's centre within this of its goal
# and its rotation within this angle of the goal's.
POSITION_TOLERANCE = 0.02  # m
ANGLE_TOLERANCE = np.radians(10.0)  # rad


@dataclasses.dataclass
class FollowerConfig:
    """The Cartesian follower's gains and limits."""

    position_gain: float = 4.0        # 1/s: Cartesian speed per metre of position error
    orientation_gain: float = 3.0     # 1/s: angular speed per radian of orientation error
    damping: float = 0.03             # damped least squares: lambda (m, rad)
    # The orientation's weight against the position's (m per rad) in the least squares: at
    # the edge of the arm's reach the hand tilts rather than stop short.
    orientation_weight: float = 0.3
    max_joint_speed: float = 1.0      # rad/s, every joint (the whole command is scaled)
    limit_margin: float = 0.03        # rad kept from every joint limit
    nullspace_gain: float = 0.5       # 1/s toward ``nominal`` in the redundant direction
    nominal: tuple = (0.75, -0.3, 0.0, 1.3, 0.0, 0.5, 0.0)  # the data's sampling centre


class CartesianFollower:
    """Joint velocities that move the hand frame toward a target pose, on a plant's
    kinematics (its own Context: only the arm's positions are set).

    ``plant`` is the station's (or any plant with Baxter's right arm); ``limits`` the arm's
    joint limits (lower, upper)."""

    def __init__(self, plant, instance, limits, config: FollowerConfig | None = None):
        self.config = config or FollowerConfig()
        self._plant = plant
        self._instance = instance
        self._context = plant.CreateDefaultContext()
        self._frame = plant.GetFrameByName(HAND_FRAME)
        self._columns = [plant.GetJointByName(j, instance).velocity_start()
                         for j in RIGHT_ARM_JOINTS]
        self._lower, self._upper = (np.asarray(x, float) for x in limits)

    def hand_pose(self, q) -> np.ndarray:
        """X_WG (4x4) of the hand frame at arm positions q."""
        self._plant.SetPositions(self._context, self._instance, np.asarray(q, float))
        return self._frame.CalcPoseInWorld(self._context).GetAsMatrix4()

    def velocity(self, q, p_target, R_target, max_speed: float) -> np.ndarray:
        """(7,) rad/s toward the hand at ``p_target`` (world, m) with orientation
        ``R_target`` (3x3), the hand's speed at most ``max_speed`` (m/s)."""
        c = self.config
        q = np.asarray(q, float)
        X = self.hand_pose(q)
        J = self._plant.CalcJacobianSpatialVelocity(
            self._context, JacobianWrtVariable.kV, self._frame, np.zeros(3),
            self._plant.world_frame(), self._plant.world_frame())[:, self._columns]
        v = c.position_gain * (np.asarray(p_target, float) - X[:3, 3])
        speed = np.linalg.norm(v)
        if speed > max_speed:
            v *= max_speed / speed
        w = c.orientation_gain * rotation_error(X[:3, :3], R_target)
        twist = np.concatenate([w, v])  # Drake's spatial velocity: angular first
        weight = np.array([c.orientation_weight] * 3 + [1.0] * 3)[:, None]
        Jw = weight * J
        J_pinv = Jw.T @ np.linalg.inv(Jw @ Jw.T + c.damping**2 * np.eye(6))
        qdot = J_pinv @ (weight[:, 0] * twist)
        null = np.eye(NUM_JOINTS) - J_pinv @ Jw
        qdot += null @ (c.nullspace_gain * (np.asarray(c.nominal, float) - q))
        return self.limit(q, qdot)

    def reach(self, q, targets, R_target, tolerance: float = 0.01, dt: float = 1.0 / 30.0,
              max_steps: int = 150, speed: float = 0.2) -> tuple[np.ndarray, float]:
        """Where the follower's own steps (each velocity integrated over ``dt``, no
        dynamics) bring the arm from q through the points ``targets`` in turn, each until
        within ``tolerance`` or ``max_steps``: (the arm's positions, the largest distance
        left to a target)."""
        q = np.asarray(q, float).copy()
        worst = 0.0
        for target in targets:
            target = np.asarray(target, float)
            for _ in range(max_steps):
                if np.linalg.norm(self.hand_pose(q)[:3, 3] - target) < tolerance:
                    break
                q = np.clip(q + dt * self.velocity(q, target, R_target, speed),
                            self._lower, self._upper)
            worst = max(worst, float(np.linalg.norm(self.hand_pose(q)[:3, 3] - target)))
        return q, worst

    def limit(self, q, qdot, dt: float = 1.0 / 30.0) -> np.ndarray:
        """``qdot`` scaled to the joint speed limit, then each joint stopped short of its
        limits over ``dt``."""
        c = self.config
        top = np.max(np.abs(qdot))
        if top > c.max_joint_speed:
            qdot = qdot * (c.max_joint_speed / top)
        lo = (self._lower + c.limit_margin - q) / dt
        hi = (self._upper - c.limit_margin - q) / dt
        return np.clip(qdot, np.minimum(lo, 0.0), np.maximum(hi, 0.0))


def rotation_error(R, R_target) -> np.ndarray:
    """The rotation vector (world frame, rad) that turns R into R_target."""
    aa = RotationMatrix(np.asarray(R_target) @ np.asarray(R).T).ToAngleAxis()
    return aa.axis() * aa.angle()


def hand_orientation(direction, across=None, R_now=None) -> np.ndarray:
    """The hand's orientation for a push along ``direction`` (world x, y): fingers (z)
    down, the finger pair (y) along ``across`` (world x, y; default: across the push, at
    right angles to it). Of the two such (y along +across or -across) the one nearer
    ``R_now``, so that the wrist turns at most a quarter turn."""
    d = np.asarray(direction, float)[:2]
    a = np.array([-d[1], d[0]]) if across is None else np.asarray(across, float)[:2]
    a = a / max(np.linalg.norm(a), 1e-12)
    y = np.array([a[0], a[1], 0.0])
    if R_now is not None and np.dot(np.asarray(R_now)[:, 1], y) < 0:
        y = -y
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(y, z), y, z])


@dataclasses.dataclass
class PushPrimitive:
    """One push: along ``direction`` (world x, y), the contact ``offset`` (-1..1) along the
    box's side (off-centre pushes turn it), the hand going ``distance`` (m) past the
    contact point, its finger pair along ``across`` (world x, y; None: at right angles to
    the push). The box's side turns flush with the finger pair as it is pushed, so
    ``across`` sets the yaw it ends at. ``stop_at_goal``: end the push once the box's
    progress along the direction reaches the goal's (the scripted push); else only at the
    push's end or when the box stops following."""

    direction: tuple
    offset: float = 0.0
    distance: float = 0.1
    across: tuple | None = None
    stop_at_goal: bool = False


@dataclasses.dataclass
class PushSettings:
    """The executor's speeds, tolerances and time-outs."""

    free_speed: float = 0.2          # m/s, the hand away from the box
    descend_speed: float = 0.1       # m/s, down onto the pre-contact point
    push_speed: float = 0.06         # m/s, in contact
    reach_tolerance: float = 0.01    # m, a free-space waypoint is reached within this
    contact_tolerance: float = 0.005 # m, the pre-contact point and the push's end
    turn_tolerance: float = 0.1      # rad, the hand's orientation at the pre-contact point
    retreat: float = 0.02            # m backed off along -direction before the lift
    waypoint_timeout: float = 4.0    # s, a waypoint not reached by then is given up
    # A push ends when the box's progress along the direction grew less than
    # ``stall_distance`` in ``stall_time``, once the hand has gone past the contact point.
    stall_distance: float = 0.002    # m
    stall_time: float = 0.6          # s
    settle_time: float = 0.2         # s the hand waits above the box before the next plan
    max_pushes: int = 8              # the executor stops (done, failed) after this many


@dataclasses.dataclass
class PushState:
    """The executor's state: the phase, the push's waypoints and its bookkeeping."""

    phase: str = "plan"  # plan, rise, above, descend, push, retreat, lift, wait, done
    time_in_phase: float = 0.0
    primitive: PushPrimitive | None = None
    waypoints: np.ndarray | None = None  # (3, 3): above, pre-contact, end
    target: np.ndarray | None = None     # the rise's, retreat's and lift's point
    R_target: np.ndarray | None = None
    start_xy: np.ndarray | None = None   # the box's centre when the push began
    goal_progress: float = np.inf        # the goal's projection on the push's line
    progress_log: tuple = ()             # (time, progress) over the last stall_time
    pushes: int = 0
    failed: bool = False
    reason: str = ""
    command: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(NUM_JOINTS))


# A planner: (X_WO now, X_WO goal, arm positions, pushes made) -> the next push (or a list
# of them, best first: the executor makes the first whose pre-contact point the arm
# reaches), or None when the box is where it should be (or no push is worth making).
Planner = Callable[[np.ndarray, np.ndarray, np.ndarray, int],
                   "PushPrimitive | list[PushPrimitive] | None"]


class PushExecutor:
    """Executes pushes one after another, at the controller's period, as a function of
    the state (``PushState``), the arm's positions and the box's pose (world). ``planner``
    chooses each push; ``None`` from it ends the run (done). Of several pushes the planner
    offers, the first the arm reaches (``CartesianFollower.reach``) is made: the far side
    of the table is out of the arm's reach at the approach height."""

    def __init__(self, follower: CartesianFollower, object_config: ObjectConfig,
                 planner: Planner, period: float, settings: PushSettings | None = None):
        self.follower = follower
        self.object = object_config
        self.planner = planner
        self.period = period
        self.settings = settings or PushSettings()

    def step(self, state: PushState, q, X_WO, X_goal) -> PushState:
        """The next state; its ``command`` is the joint velocities for the next period."""
        s = dataclasses.replace(state, time_in_phase=state.time_in_phase + self.period)
        if s.phase == "done":
            s.command = np.zeros(NUM_JOINTS)
            return s
        if s.phase == "plan":
            s = self._plan(s, q, X_WO, X_goal)
            if s.phase == "done":
                s.command = np.zeros(NUM_JOINTS)
                return s
        X_G = self.follower.hand_pose(q)
        p = X_G[:3, 3]
        above, pre, end = s.waypoints
        d = np.asarray(s.primitive.direction, float)
        d3 = np.array([d[0], d[1], 0.0])
        cfg = self.settings
        target, speed = None, cfg.free_speed
        if s.phase == "rise":
            target = s.target
            if self._reached(p, target, cfg.reach_tolerance, s):
                s = self._next(s, "above")
        if s.phase == "above":
            target = above
            if self._reached(p, target, cfg.reach_tolerance, s):
                s = self._next(s, "descend")
        if s.phase == "descend":
            target, speed = pre, cfg.descend_speed
            turned = np.linalg.norm(rotation_error(X_G[:3, :3], s.R_target)) \
                < cfg.turn_tolerance
            if (np.linalg.norm(p - pre) < cfg.contact_tolerance and turned) \
                    or s.time_in_phase > cfg.waypoint_timeout:
                s = self._next(s, "push")
                s.start_xy = np.asarray(X_WO)[:2, 3].copy()
                s.goal_progress = float(np.dot(np.asarray(X_goal)[:2, 3] - s.start_xy, d))
                s.progress_log = ()
        if s.phase == "push":
            target, speed = end, cfg.push_speed
            progress = float(np.dot(np.asarray(X_WO)[:2, 3] - s.start_xy, d))
            log = tuple((t, x) for t, x in s.progress_log
                        if s.time_in_phase - t <= cfg.stall_time) + ((s.time_in_phase,
                                                                       progress),)
            s.progress_log = log
            stalled = (np.dot(p - pre, d3) > _CONTACT_GAP
                       and log[-1][0] - log[0][0] >= cfg.stall_time - 1e-9
                       and log[-1][1] - min(x for _, x in log) < cfg.stall_distance)
            passed = s.primitive.stop_at_goal and progress >= s.goal_progress
            at_end = np.linalg.norm(p - end) < cfg.contact_tolerance
            if passed or at_end or stalled or s.time_in_phase > _push_timeout(
                    s.primitive, cfg):
                s.reason = ("reached the goal's projection" if passed else "push end"
                            if at_end else "box stopped following" if stalled else
                            "push timed out")
                s = self._next(s, "retreat")
                s.target = p - d3 * cfg.retreat
        if s.phase == "retreat":
            target, speed = s.target, cfg.descend_speed
            if self._reached(p, target, cfg.contact_tolerance, s):
                s = self._next(s, "lift")
                s.target = np.array([p[0], p[1], above[2]])
        if s.phase == "lift":
            target, speed = s.target, cfg.descend_speed
            if self._reached(p, target, cfg.reach_tolerance, s):
                s = self._next(s, "wait")
        if s.phase == "wait":
            target = s.target
            if s.time_in_phase >= cfg.settle_time:
                s = self._next(s, "plan")
                s.command = np.zeros(NUM_JOINTS)
                return s
        s.command = self.follower.velocity(q, target, s.R_target, speed)
        return s

    def _reached(self, p, target, tolerance, s) -> bool:
        return (np.linalg.norm(p - target) < tolerance
                or s.time_in_phase > self.settings.waypoint_timeout)

    @staticmethod
    def _next(s: PushState, phase: str) -> PushState:
        return dataclasses.replace(s, phase=phase, time_in_phase=0.0)

    def _plan(self, s: PushState, q, X_WO, X_goal) -> PushState:
        if s.pushes >= self.settings.max_pushes:
            return dataclasses.replace(s, phase="done", failed=True,
                                       reason=f"{s.pushes} pushes made (max_pushes)")
        plan = self.planner(np.asarray(X_WO), np.asarray(X_goal), np.asarray(q), s.pushes)
        if plan is None:
            return dataclasses.replace(s, phase="done", reason="planner: done")
        choices = [plan] if isinstance(plan, PushPrimitive) else list(plan)
        X_G = self.follower.hand_pose(q)
        for primitive in choices:
            waypoints, R = self.waypoints(primitive, X_WO, X_G)
            if len(choices) == 1 or self.reachable(q, waypoints, R):
                break
        else:
            return dataclasses.replace(s, phase="done", failed=True,
                                       reason="no push the arm can reach")
        s = dataclasses.replace(s, primitive=primitive, waypoints=waypoints,
                                pushes=s.pushes + 1, R_target=R, time_in_phase=0.0)
        # Below the approach height (the start, or a lift cut short) the hand first rises.
        low = X_G[2, 3] < waypoints[0][2] - self.settings.reach_tolerance
        s.phase = "rise" if low else "above"
        s.target = np.array([X_G[0, 3], X_G[1, 3], waypoints[0][2]])
        return s

    def reachable_push(self, q, primitive: PushPrimitive, X_WO) -> bool:
        """Whether the arm at q reaches ``primitive``'s approach to the box at X_WO."""
        waypoints, R = self.waypoints(primitive, X_WO, self.follower.hand_pose(q))
        return self.reachable(q, waypoints, R)

    def reachable(self, q, waypoints, R) -> bool:
        """Whether the follower brings the hand from q to within ``reach_tolerance`` of
        the push's point above the pre-contact point and of the pre-contact point."""
        tolerance = self.settings.reach_tolerance
        return self.follower.reach(q, waypoints[:2], R, tolerance)[1] < tolerance

    def waypoints(self, primitive: PushPrimitive, X_WO, X_G) -> tuple[np.ndarray, np.ndarray]:
        """A push's waypoints (above, pre-contact, end) and the hand's orientation for it,
        from the box at X_WO and the hand at X_G."""
        waypoints = push_waypoints(self.object, X_WO, primitive.direction, primitive.offset,
                                   primitive.distance)
        return waypoints, hand_orientation(primitive.direction, primitive.across,
                                           np.asarray(X_G)[:3, :3])


# The hand is this far past the pre-contact point (along the push) before a box that does
# not follow counts as stalled: the pre-contact clearance, and a little more.
_CONTACT_GAP = PUSH_CLEARANCE + 0.01


def _push_timeout(primitive: PushPrimitive, cfg: PushSettings) -> float:
    """Time enough for the push at its speed, twice over."""
    return 2.0 * (primitive.distance + _CONTACT_GAP) / cfg.push_speed + 1.0


def straight_push_planner(position_tolerance: float = 0.75 * POSITION_TOLERANCE,
                          angle_tolerance: float = 0.75 * ANGLE_TOLERANCE,
                          overshoot: float = 0.02, nudge: float = 0.015,
                          max_skew: float = np.radians(20.0), square: bool = True,
                          reachable=None) -> Planner:
    """The scripted plan: a straight push along the line from the box to its goal, as far
    as the goal (``stop_at_goal``; the hand's end ``overshoot`` beyond it).

    The box's side turns flush with the finger pair as it is pushed, so the pair is set
    flush with the goal pose's side that faces the push: the box turns to the goal's yaw
    as it goes. Askew to the push by more than ``max_skew``, the box would slide along the
    fingers and off them: then (``square``) the pushes go square to the goal's sides,
    first to the one facing the line, as far as the goal's projection on its normal, the
    rest left to the next push. Where ``reachable(q, primitive, X_WO)`` says the arm
    could not make the second of those (the far side of the table is out of its reach),
    the line push with the pair turned only ``max_skew`` from square comes first instead;
    it does too without ``square``. Where only the yaw is off, a push square to a side of
    the goal, as far as the goal's projection on its normal and 5 mm more, at most
    ``nudge`` (m past the contact).

    The pushes square to the goal's other sides that bring the box nearer follow as
    fallbacks (the executor makes the first the arm reaches). None once within tolerance
    (by default 3/4 of the task's, so that the box's last settling keeps it inside)."""

    def plan(X_WO, X_goal, q, pushes):
        distance, angle = planar_error(X_WO, X_goal)
        if distance < position_tolerance and angle < angle_tolerance:
            return None
        offset = X_goal[:2, 3] - X_WO[:2, 3]
        sides = goal_sides(X_goal)  # outward normals
        order = np.argsort([np.dot(-n, offset) for n in sides])[::-1]  # toward the goal
        if distance < position_tolerance:  # the yaw is off: turn it, going no further
            # As far as the goal's projection and half a centimetre more, at most a nudge.
            return [_square(sides[k], float(np.clip(np.dot(-sides[k], offset) + 0.005,
                                                     0.005, nudge)), False) for k in order]
        # Square to a side of the goal, as far as the goal's projection on its normal.
        squares = [_square(sides[j], float(np.dot(-sides[j], offset)) + overshoot, True)
                   for j in order if np.dot(-sides[j], offset) > 0.25 * position_tolerance]
        d = offset / np.linalg.norm(offset)
        inward = -sides[order[0]]  # the goal's side facing the push, pushed in
        skew = float(np.arctan2(d[0] * inward[1] - d[1] * inward[0], np.dot(d, inward)))
        if square and abs(skew) > max_skew and (
                reachable is None or len(squares) < 2
                or _both_reachable(reachable, q, X_WO, X_goal, squares, overshoot)):
            return squares
        skew = float(np.clip(skew, -max_skew, max_skew))
        c, s = np.cos(skew), np.sin(skew)
        normal = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
        return [PushPrimitive(direction=(float(d[0]), float(d[1])),
                              across=(float(-normal[1]), float(normal[0])),
                              distance=distance + overshoot, stop_at_goal=True), *squares]

    return plan


def _both_reachable(reachable, q, X_WO, X_goal, squares, overshoot: float) -> bool:
    """Whether the arm reaches the first two square pushes: the second from where the
    first would leave the box (moved along its direction, turned to the goal's yaw)."""
    first, second = squares[:2]
    X_next = np.array(X_goal, float)
    X_next[:2, 3] = np.asarray(X_WO)[:2, 3] + (first.distance - overshoot) * np.asarray(
        first.direction)
    return reachable(q, first, X_WO) and reachable(q, second, X_next)


def _square(side, distance: float, stop_at_goal: bool) -> PushPrimitive:
    """A push square to the box side with outward normal ``side``, pushing it in."""
    return PushPrimitive(direction=(float(-side[0]), float(-side[1])),
                         across=(float(-side[1]), float(side[0])), distance=distance,
                         stop_at_goal=stop_at_goal)


def goal_sides(X_WO) -> list[np.ndarray]:
    """The outward normals (world x, y) of the box's four sides at X_WO."""
    R = np.asarray(X_WO)[:2, :2]
    return [R[:, 0], R[:, 1], -R[:, 0], -R[:, 1]]



class PushController(LeafSystem):
    """A push controller: ``PushExecutor``'s step at ``rate_hz`` (a periodic discrete
    update, first at t = 0), its ``PushState`` in the Context.

    Inputs ``object_pose_in_camera`` (4x4, the box's pose in the camera frame, what the
    station's ``object.pose_in_camera`` or a pose estimator gives) and
    ``position_measured`` (7, rad). ``X_WC`` is the camera's pose in the world as the
    controller believes it (the calibration: the nominal one, even when the noisy
    station's camera is jittered). The goal, the box's pose in the world (4x4), is a
    parameter: ``set_goal``. Outputs ``velocity_command`` (7, rad/s) and ``done`` (1).
    ``step_seconds(context)`` is the wall time of every step so far (the control rate)."""

    def __init__(self, plant, instance, limits, object_config: ObjectConfig, planner: Planner,
                 X_WC, rate_hz: float = 30.0, settings: PushSettings | None = None,
                 follower_config: FollowerConfig | None = None):
        super().__init__()
        self._X_WC = np.asarray(X_WC, float)
        self.executor = PushExecutor(CartesianFollower(plant, instance, limits,
                                                       follower_config),
                                     object_config, planner, 1.0 / rate_hz, settings)
        self._pose = self.DeclareAbstractInputPort("object_pose_in_camera",
                                                   AbstractValue.Make(np.eye(4)))
        self._q = self.DeclareVectorInputPort("position_measured", NUM_JOINTS)
        self._state = self.DeclareAbstractState(AbstractValue.Make(PushState()))
        # NaN until set_goal: a controller never pushes toward a goal it was not given.
        self._goal = self.DeclareAbstractParameter(AbstractValue.Make(np.full((4, 4),
                                                                              np.nan)))
        self._timing = self.DeclareAbstractState(AbstractValue.Make([]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "velocity_command", NUM_JOINTS,
            lambda context, out: out.SetFromVector(self.state(context).command),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareVectorOutputPort(
            "done", 1,
            lambda context, out: out.SetFromVector([float(self.state(context).phase
                                                          == "done")]),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def state(self, context) -> PushState:
        return context.get_abstract_state(int(self._state)).get_value()

    def set_state(self, context, state: PushState) -> None:
        """Starts the executor from ``state`` (the oracle's model starts at a push)."""
        context.get_mutable_abstract_state(int(self._state)).set_value(state)

    def step_seconds(self, context) -> list[float]:
        return list(context.get_abstract_state(int(self._timing)).get_value())

    def set_goal(self, context, X_WO_goal) -> None:
        """The box's goal pose in the world (4x4)."""
        context.get_mutable_abstract_parameter(int(self._goal)).set_value(
            np.array(X_WO_goal, float))

    def goal(self, context) -> np.ndarray:
        return context.get_abstract_parameter(int(self._goal)).get_value()

    def object_pose_in_world(self, context) -> np.ndarray:
        return self._X_WC @ np.asarray(self._pose.Eval(context))

    def _update(self, context, state):
        start = time.perf_counter()
        goal = self.goal(context)
        if not np.all(np.isfinite(goal)):
            raise ValueError(f"{type(self).__name__} has no goal: call set_goal(context, "
                             "X_WO_goal) with the box's goal pose (world, 4x4) first.")
        new = self.executor.step(self.state(context), self._q.Eval(context),
                                 self.object_pose_in_world(context), goal)
        state.get_mutable_abstract_state(int(self._state)).set_value(new)
        timing = self.step_seconds(context) + [time.perf_counter() - start]
        state.get_mutable_abstract_state(int(self._timing)).set_value(timing)


class ScriptedPush(PushController):
    """The hand-written push controller: straight pushes along the line from the box to
    its goal, re-aimed from the box's pose after every push (``straight_push_planner``),
    until it is within ``POSITION_TOLERANCE`` and ``ANGLE_TOLERANCE`` of the goal.
    ``PushController``'s ports; the box's pose input is in the camera frame."""

    def __init__(self, plant, instance, limits, object_config: ObjectConfig, X_WC,
                 rate_hz: float = 30.0, settings: PushSettings | None = None,
                 **planner_options):
        super().__init__(plant, instance, limits, object_config, lambda *_: None, X_WC,
                         rate_hz, settings)
        self.executor.planner = straight_push_planner(
            reachable=self.executor.reachable_push, **planner_options)


def close_push_loop(builder, station, controller) -> None:
    """Wires a ``PushController`` to a station's ports in ``builder``: the box's pose in the
    camera and the arm's positions in, the velocity command out."""
    builder.Connect(station.GetOutputPort("object.pose_in_camera"),
                    controller.GetInputPort("object_pose_in_camera"))
    builder.Connect(station.GetOutputPort("baxter.position_measured"),
                    controller.GetInputPort("position_measured"))
    builder.Connect(controller.GetOutputPort("velocity_command"),
                    station.GetInputPort("baxter.velocity_command"))
