"""Motions the data is recorded from: whole-arm moves to IK targets, and babbling.

Every motion is a planned joint-position function ``q(t)`` that starts at the arm's
current configuration and stays inside the in-view box (``sampling.center +- half_range``,
clipped to the joint limits). The recorder executes it through the station's
velocity-command port at the frame rate, sending ``(q(t_{k+1}) - q(t_k)) / dt`` at frame
k, exactly as a visual servo sends its commands.

* **Whole-arm**: a target point for the gripper is drawn as the forward kinematics of a
  random in-view configuration, checked to project inside the image, and reached from
  the current configuration with Drake's ``InverseKinematics``; the joints follow a
  minimum-jerk trajectory whose peak speed respects the configured speed and the
  velocity limits.
* **Babbling**: a random subset of joints (or one joint), each picked with the configured
  weight, moves with a trapezoidal velocity profile (ramps of ``ramp_time``) at a random
  signed speed, reduced where the box leaves too little room.
* **Push** (object scenes only, ``object.push_fraction`` of the motions): the gripper, its
  fingers pointing down, lifts, moves above a contact point sampled on a side of the box,
  comes down beside it and pushes it along a sampled direction
  (``object_scene.push_waypoints``); the joints follow a smooth cubic spline through IK
  solutions of the waypoints, timed by the approach and push speeds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve
from pydrake.trajectories import PiecewisePolynomial

from ..sim import object_scene
from ..sim.camera import project
from ..sim.se3 import inverse
from .sampling import sample_configurations

END_EFFECTOR_BODY = "right_gripper"
PUSH_ATTEMPTS = 3  # sampled pushes tried before the motion falls back to today's kinds


@dataclasses.dataclass
class Motion:
    """A planned joint motion: ``kind`` is "whole_arm", "babble" or "push"."""

    kind: str
    start: np.ndarray          # (7,) configuration at t = 0
    duration: float            # s
    joints: np.ndarray         # indices of the driven joints
    # Whole-arm: the goal; babbling: the peak velocity per joint (0 for idle joints).
    goal: np.ndarray | None = None
    peak_velocity: np.ndarray | None = None
    ramp_time: float = 0.0
    # Push: the joint spline through the waypoints' IK solutions.
    spline: PiecewisePolynomial | None = None

    def position(self, t) -> np.ndarray:
        """Planned positions at times t (scalar or (n,)): (7,) or (n, 7)."""
        t = np.asarray(t, float)
        tt = np.clip(t, 0.0, self.duration)[..., None]
        if self.kind == "push":
            q = self.spline.vector_values(np.atleast_1d(tt[..., 0]).tolist()).T
            return q.reshape(*t.shape, -1)
        if self.kind == "whole_arm":
            s = tt / self.duration
            blend = 10 * s**3 - 15 * s**4 + 6 * s**5
            return self.start + blend * (self.goal - self.start)
        return self.start + self.peak_velocity * _trapezoid_integral(tt, self.duration,
                                                                     self.ramp_time)


def _trapezoid_integral(t, duration, ramp):
    """Integral of a unit trapezoidal velocity profile (ramps of ``ramp`` s) from 0 to t."""
    up = np.minimum(t, ramp)
    flat = np.clip(t - ramp, 0.0, duration - 2 * ramp)
    down = np.clip(t - (duration - ramp), 0.0, ramp)
    return up**2 / (2 * ramp) + flat + down - down**2 / (2 * ramp)


def in_view_box(config, lower, upper) -> tuple[np.ndarray, np.ndarray]:
    """The box of configurations the data stays in (sampling box clipped to the limits)."""
    center = np.asarray(config.sampling.center, float)
    half = np.asarray(config.sampling.half_range, float)
    return np.maximum(center - half, lower), np.minimum(center + half, upper)


class MotionGenerator:
    """Draws motions for one station; all randomness comes from the ``rng`` passed in."""

    def __init__(self, config, plant, velocity_limits: np.ndarray, X_WC: np.ndarray,
                 intrinsics):
        self._config = config
        self._motions = config.motions
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self._lower = plant.GetPositionLowerLimits()
        self._upper = plant.GetPositionUpperLimits()
        self._box = in_view_box(config, self._lower, self._upper)
        self._vmax = np.asarray(velocity_limits, float) * self._motions.velocity_limit_fraction
        self._ee = plant.GetBodyByName(END_EFFECTOR_BODY).body_frame()
        self._X_CW = inverse(np.asarray(X_WC, float))
        self._K = intrinsics
        weights = np.asarray(self._motions.joint_weights, float)
        self._joint_p = weights / weights.sum()

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        return self._box

    def sample_start(self, rng: np.random.Generator) -> np.ndarray:
        return sample_configurations(self._config.sampling, self._lower, self._upper, 1, rng)[0]

    def next_motion(self, q: np.ndarray, rng: np.random.Generator,
                    object_pose: np.ndarray | None = None) -> Motion:
        """The next motion from q; in an object scene (``object_pose``, the box's pose in
        the world) a push with probability ``object.push_fraction``."""
        q = np.clip(np.asarray(q, float), *self._box)
        if object_pose is not None and rng.random() < self._config.object.push_fraction:
            for _ in range(PUSH_ATTEMPTS):  # IK often finds no way to a sampled push
                motion = self.push(q, rng, object_pose)
                if motion is not None:
                    return motion
        if rng.random() < self._motions.whole_arm_fraction:
            return self.whole_arm(q, rng)
        return self.babble(q, rng)

    # Whole-arm motions -----------------------------------------------------------------
    def end_effector_position(self, q: np.ndarray) -> np.ndarray:
        self._plant.SetPositions(self._context, q)
        return self._ee.CalcPoseInWorld(self._context).translation()

    def target_in_view(self, p_W: np.ndarray) -> bool:
        p_C = self._X_CW[:3, :3] @ p_W + self._X_CW[:3, 3]
        col, row = project(p_C, self._K)
        m = self._motions.target_margin_px
        return bool(p_C[2] > 0 and m <= col <= self._K.width - 1 - m
                    and m <= row <= self._K.height - 1 - m)

    def solve_ik(self, q_start: np.ndarray, p_target: np.ndarray,
                 tolerance: float = 0.005, fingers_down: float | None = None
                 ) -> np.ndarray | None:
        """A configuration in the box that puts the gripper within ``tolerance`` of the
        target, close to ``q_start``; None when the solver finds none. ``fingers_down``:
        the fingers (the gripper frame's z) within this angle (rad) of straight down."""
        ik = InverseKinematics(self._plant, self._context, with_joint_limits=True)
        q = ik.q()
        ik.AddPositionConstraint(self._ee, np.zeros(3), self._plant.world_frame(),
                                 p_target - tolerance, p_target + tolerance)
        if fingers_down is not None:
            ik.AddAngleBetweenVectorsConstraint(self._plant.world_frame(), [0.0, 0.0, -1.0],
                                                self._ee, [0.0, 0.0, 1.0], 0.0, fingers_down)
        prog = ik.get_mutable_prog()
        prog.AddBoundingBoxConstraint(self._box[0], self._box[1], q)
        prog.AddQuadraticErrorCost(np.eye(len(q_start)), q_start, q)
        prog.SetInitialGuess(q, q_start)
        result = Solve(prog)
        if not result.is_success():
            return None
        return np.clip(result.GetSolution(q), *self._box)

    def whole_arm(self, q: np.ndarray, rng: np.random.Generator, attempts: int = 10) -> Motion:
        goal = None
        for _ in range(attempts):
            q_sample = self.sample_start(rng)
            p_target = self.end_effector_position(q_sample)
            if not self.target_in_view(p_target):
                continue
            goal = self.solve_ik(q, p_target)
            if goal is None:  # the sampled configuration itself reaches the target
                goal = q_sample
            break
        if goal is None:
            goal = self.sample_start(rng)
        # Minimum-jerk peak speed is 1.875 |dq| / T.
        speed = np.minimum(self._motions.whole_arm_speed, self._vmax)
        duration = max(self._motions.whole_arm_min_duration,
                       float(np.max(1.875 * np.abs(goal - q) / speed)))
        return Motion("whole_arm", q.copy(), duration, np.arange(len(q)), goal=goal)

    # Pushes ----------------------------------------------------------------------------
    def push(self, q: np.ndarray, rng: np.random.Generator,
             X_WO: np.ndarray) -> Motion | None:
        """A push of the box at X_WO (world), or None where IK finds no way to it.

        The direction is uniform, or within 90 degrees of the way back to the region's
        centre once the box has left the middle half of the region, so that a trajectory's
        pushes keep it on the table."""
        o = self._config.object
        centre = np.asarray(o.region_center, float)
        away = centre - np.asarray(X_WO)[:2, 3]
        if np.any(np.abs(away) > 0.5 * np.asarray(o.region_half_range)):
            angle = np.arctan2(away[1], away[0]) + rng.uniform(-0.5, 0.5) * np.pi
        else:
            angle = rng.uniform(-np.pi, np.pi)
        distance = rng.uniform(*o.push_distance)
        offset = rng.uniform(-1.0, 1.0)
        above, pre, end = object_scene.push_waypoints(
            o, X_WO, [np.cos(angle), np.sin(angle)], offset, distance)
        start = self.end_effector_position(q)
        points = [np.array([*start[:2], max(start[2], above[2])]), above, pre]
        points += [pre + (end - pre) * f for f in (1 / 3, 2 / 3, 1.0)]
        speeds = [self._config.object.approach_speed] * 3 + [o.push_speed] * 3
        qs, times = [q], [0.0]
        for point, speed in zip(points, speeds, strict=True):
            q_next = self.solve_ik(qs[-1], point, fingers_down=0.35)
            if q_next is None:
                return None
            travel = np.linalg.norm(point - self.end_effector_position(qs[-1]))
            # Cubic splines peak near 1.5x the mean speed: keep that within the limits.
            joint_time = float(np.max(1.5 * np.abs(q_next - qs[-1]) / self._vmax))
            times.append(times[-1] + max(travel / speed, joint_time, 0.1))
            qs.append(q_next)
        spline = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            np.array(times), np.stack(qs, axis=1), np.zeros(len(q)), np.zeros(len(q)))
        return Motion("push", q.copy(), times[-1], np.arange(len(q)), goal=qs[-1],
                      spline=spline)

    # Babbling --------------------------------------------------------------------------
    def babble(self, q: np.ndarray, rng: np.random.Generator) -> Motion:
        m = self._motions
        n = len(q)
        if rng.random() < m.single_joint_fraction:
            count = 1
        else:
            count = int(rng.integers(2, n + 1))
        joints = np.sort(rng.choice(n, size=count, replace=False, p=self._joint_p))
        duration = float(rng.uniform(*m.babble_duration))
        ramp = min(m.ramp_time, duration / 2)
        travel_time = duration - ramp  # displacement = v * (duration - ramp)
        lo, hi = self._box
        velocity = np.zeros(n)
        for j in joints:
            speed = min(rng.uniform(*m.babble_speed) * m.speed_scale[j], self._vmax[j])
            sign = 1.0 if rng.random() < 0.5 else -1.0
            room = {1.0: hi[j] - q[j], -1.0: q[j] - lo[j]}
            if speed * travel_time > room[sign] and room[-sign] > room[sign]:
                sign = -sign
            speed = min(speed, max(room[sign], 0.0) / travel_time)
            velocity[j] = sign * speed
        return Motion("babble", q.copy(), duration, joints, peak_velocity=velocity,
                      ramp_time=ramp)


def frame_commands(motion: Motion, dt: float) -> np.ndarray:
    """Velocity commands (n, 7) that follow ``motion`` sampled every ``dt`` seconds."""
    steps = max(1, int(np.ceil(motion.duration / dt - 1e-9)))
    q = motion.position(np.arange(steps + 1) * dt)
    return np.diff(q, axis=0) / dt
