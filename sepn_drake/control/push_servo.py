"""The push servo: PoseMPC over a learned transition that moves the object's pose.

An object-scene SE3-Pose-Net (``num_parts`` 9: background, the seven links, the box) gives
the poses of the links and of the box from the depth image; its transition predicts how
all of them move under a joint-velocity command, the box's included (pushed, or resting).
``PushMPC`` plans joint velocities with MPPI (``mpc.mppi``, the arm's planner) over that
transition, with a cost on the planned poses:

* the box's pose error against the goal image's box pose (position, and rotation about the
  table's normal), over the current error, as PoseMPC's arm cost is;
* a reach term, the only use of the arm's poses: the fingertips (a fixed point of the w2
  link, from Baxter's kinematics) kept at the contact point behind the box (as predicted at
  each planned step) on the line to the goal, reached over the top first, and while
  pushing a little past it (``push_lead``): the box's error alone cannot change before the
  hand touches the box, which a plan of a short horizon from afar does not;
* smoothness of the controls, as PoseMPC's.

No ground truth: the box's pose, the goal's and the hand's are the encoder's; the table's
normal comes from the camera's known placement, the fingertip offset and the push geometry
(``object_scene.PUSH_*``) from the scene's description.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from ..config import NUM_JOINTS
from ..sim.object_scene import APPROACH_HEIGHT, PUSH_CLEARANCE
from .mpc import Rollouts, limit_controls, mppi
from .servo_config import MPCConfig, ServoConfig
from .steps import gauss_newton_step

HAND_CHANNEL = 7  # the w2 link's pose channel (0 background, 1..7 links, 8 the object)
OBJECT_CHANNEL = 8
REACH_TIME = 0.4  # s: the reach seed closes the fingertips' gap over this


@dataclasses.dataclass
class PushServoConfig:
    """The push servo's settings (``PushMPC``)."""

    rate_hz: float = 15.0         # plans per second; the command holds in between
    u_max: float = 0.8            # rad/s per joint
    horizon: int = 6              # planned controls, each held ``step`` periods
    step: int = 2
    samples: int = 48
    iterations: int = 2
    noise: float = 0.5            # MPPI's noise, x u_max
    temperature: float = 0.1
    max_accel: float = 8.0        # rad/s^2
    smoothness: float = 0.02
    terminal: float = 2.0
    rotation_weight: float = 0.3  # m per rad of the box's yaw error in its pose error
    reach_weight: float = 1.0
    # While pushing, the fingertips' target leads the predicted contact point by this (m)
    # along the push: the hand pushes through where a transition that under-predicts the
    # box's motion would hold it still.
    push_lead: float = 0.03
    reach_scale: float = 0.03     # m: a reach error of this counts as the full box error
    # Stages of the reach target, from the estimated hand and pre-contact point: over the
    # top while farther than ``beside`` (m, in the table plane) from it, then down.
    beside: float = 0.04
    # Done when the estimated box is this close to the goal's (m, rad).
    position_tolerance: float = 0.015
    angle_tolerance: float = 0.12
    controlled_joints: list[int] = dataclasses.field(default_factory=lambda: [0, 1, 2, 3, 4, 5])
    seed: int = 0                 # MPPI's noise
    # The rate rule's perturbation: Gaussian noise of this std on every encoded pose
    # (servo_models.JitteredPoses), seeded by ``seed``.
    pose_jitter: float = 0.0

    def servo_config(self) -> ServoConfig:
        """The arm servo's settings that ``mpc.mppi`` and its feasibility rules read."""
        return ServoConfig(method="mpc", u_max=self.u_max, rate_hz=self.rate_hz,
                           controlled_joints=list(self.controlled_joints),
                           mpc=MPCConfig(horizon=self.horizon, step=self.step,
                                         iterations=self.iterations, samples=self.samples,
                                         noise=self.noise, temperature=self.temperature,
                                         terminal=self.terminal, smoothness=self.smoothness,
                                         max_accel=self.max_accel, seed=self.seed))


def _yaw_error(R: np.ndarray, R_goal: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The rotation angle about ``normal`` from R_goal to R (..., 3, 3), in (-pi, pi]: the
    box turns about the table's normal only, and a cube's yaw is defined modulo 90
    degrees, so the error is folded into (-45, 45] degrees."""
    # Any box axis lying in the table plane, compared with the goal's same axis.
    a, b = R[..., :, 0], R_goal[:, 0]
    a = a - (a @ normal)[..., None] * normal
    b = b - (b @ normal) * normal
    angle = np.arctan2(np.cross(b, a) @ normal, a @ b)
    return (angle + np.pi / 4) % (np.pi / 2) - np.pi / 4


class PushCost:
    """The cost of planned pose trajectories X (B, H, K, 3, 4) under controls U (B, H, n):
    the module docstring's terms. ``previous`` is the last command (``mpc.mppi`` reads
    it)."""

    def __init__(self, config: PushServoConfig, poses, goal, previous, normal, tip, half,
                 stage: str):
        c = config
        self.c, self.normal, self.tip, self.stage = c, normal, tip, stage
        self.goal = np.asarray(goal, float)
        self.previous = np.asarray(previous, float)
        now = np.asarray(poses, float)
        self.offset = (half + PUSH_CLEARANCE) * 1.0
        self.reference = max(self._box_error(now[None, None])[0, 0], 0.01**2)
        p, g = now[OBJECT_CHANNEL, :, 3], self.goal[OBJECT_CHANNEL, :, 3]
        d = (g - p) - ((g - p) @ normal) * normal  # the push direction, in the table plane
        self.direction = d / max(np.linalg.norm(d), 1e-9)
        self.weights = np.ones(c.horizon)
        self.weights[-1] += c.terminal
        self.smoothness = c.smoothness / c.u_max**2

    def _box_error(self, X: np.ndarray) -> np.ndarray:
        p = X[..., OBJECT_CHANNEL, :, 3]
        e = np.sum(np.square(p - self.goal[OBJECT_CHANNEL, :, 3]), -1)
        yaw = _yaw_error(X[..., OBJECT_CHANNEL, :, :3], self.goal[OBJECT_CHANNEL, :, :3],
                         self.normal)
        return e + np.square(self.c.rotation_weight * yaw)

    def targets(self, X: np.ndarray) -> np.ndarray:
        """Where the fingertips should be after each planned step (B, H, 3)."""
        contact = X[..., OBJECT_CHANNEL, :, 3] - self.offset * self.direction
        if self.stage == "approach":
            return contact + APPROACH_HEIGHT * self.normal
        if self.stage == "push":
            return contact + self.c.push_lead * self.direction
        return contact

    def hand(self, X: np.ndarray) -> np.ndarray:
        R, t = X[..., HAND_CHANNEL, :, :3], X[..., HAND_CHANNEL, :, 3]
        return np.einsum("...ij,j->...i", R, self.tip) + t

    def __call__(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        box = self._box_error(X) / self.reference
        reach = np.sum(np.square(self.hand(X) - self.targets(X)), -1) / self.c.reach_scale**2
        per_step = (box if self.stage == "push" else 0.0) + self.c.reach_weight * reach
        steps = np.diff(np.concatenate([np.broadcast_to(self.previous, U[:, :1].shape), U],
                                       1), axis=1)
        return per_step @ self.weights + self.smoothness * np.square(steps).sum((1, 2))


class PushMPC(LeafSystem):
    """Plans and commands joint velocities that push the box to its goal pose.

    Inputs ``poses`` and ``goal_poses`` ((K, 3, 4) in the camera frame: the encoder's of
    the current image and of the goal image). Outputs ``joint_velocities`` (7, rad/s),
    ``done`` (1: the estimated box within tolerance of the goal's) and ``stage`` (1: 0
    approach, 1 descend, 2 push). ``transition``: a ``LearnedTransition`` (its
    ``rollout``). ``table_normal``: the table's up direction in the camera frame; ``tip``:
    the fingertips' point in the w2 link's frame; ``half``: the box's half size along the
    push (m). State in the Context: the plan, the last command, the stage, done."""

    def __init__(self, transition, config: PushServoConfig, table_normal, tip, half: float):
        super().__init__()
        self._c = config
        self._servo = config.servo_config()
        self._rollouts = Rollouts(transition, config.controlled_joints, config.step)
        self._normal = np.asarray(table_normal, float) / np.linalg.norm(table_normal)
        self._tip, self._half = np.asarray(tip, float), float(half)
        K = transition.num_poses if hasattr(transition, "num_poses") else OBJECT_CHANNEL + 1
        blank = AbstractValue.Make(np.zeros((K, 3, 4), np.float32))
        self._poses = self.DeclareAbstractInputPort("poses", blank)
        self._goal = self.DeclareAbstractInputPort("goal_poses", blank)
        n = len(config.controlled_joints)
        self._state = self.DeclareAbstractState(AbstractValue.Make(
            {"plan": np.zeros((config.horizon, n)), "command": np.zeros(NUM_JOINTS),
             "stage": 0, "done": False, "rng": np.random.default_rng(config.seed),
             "steps": []}))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.rate_hz, 0.0, self._update)
        for name, size, read in (("joint_velocities", NUM_JOINTS, lambda s: s["command"]),
                                 ("done", 1, lambda s: [float(s["done"])]),
                                 ("stage", 1, lambda s: [float(s["stage"])])):
            self.DeclareVectorOutputPort(
                name, size, lambda context, out, read=read: out.SetFromVector(
                    read(context.get_abstract_state(self._state).get_value())),
                prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def _stage(self, poses, cost: PushCost) -> int:
        """0 approach (the hand away from the contact point, in the table plane), 1 descend
        (beside it, above), 2 push."""
        X = poses[None, None]
        gap = cost.hand(X)[0, 0] - (poses[OBJECT_CHANNEL, :, 3] - cost.offset * cost.direction)
        height = gap @ self._normal
        if np.linalg.norm(gap - height * self._normal) > self._c.beside:
            return 0
        return 1 if height > 0.02 else 2

    def _reach_seed(self, poses, cost: PushCost) -> np.ndarray:
        """A plan that moves the fingertips straight at their target: a damped
        least-squares step through the transition's finite-difference Jacobian of the
        fingertips (one batched call), closing the gap over ``REACH_TIME``, held over the
        horizon. (Seen in a traced run of an early checkpoint: without it MPPI's noisy plans
        did not beat standing still near the box.)"""
        c = self._c
        n, eps = len(c.controlled_joints), 0.05
        U = np.vstack([np.zeros(n), eps * np.eye(n)])
        X = self._rollouts.step(poses, U)[:, None]  # (n + 1, 1, K, 3, 4)
        tips = cost.hand(X)[:, 0]
        J = (tips[1:] - tips[0]).T / eps  # (3, n): fingertip motion per rad/s, one step
        gap = cost.targets(poses[None, None])[0, 0] - tips[0]
        step_time = c.step / c.rate_hz
        u = gauss_newton_step(-gap, J.T, 1e-4) * step_time / REACH_TIME
        return np.tile(limit_controls(u, c.u_max, "joint"), (c.horizon, 1))

    def step_seconds(self, context) -> list[float]:
        """Wall time of each planning step so far (s)."""
        return list(context.get_abstract_state(self._state).get_value()["steps"])

    def _update(self, context, state):
        started = time.perf_counter()
        s = dict(state.get_mutable_abstract_state(self._state).get_value())
        if s["done"]:
            return
        poses = np.asarray(self._poses.Eval(context), float)
        goal = np.asarray(self._goal.Eval(context), float)
        if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(goal))):
            s["command"], s["done"] = np.zeros(NUM_JOINTS), True
            state.get_mutable_abstract_state(self._state).set_value(s)
            return
        joints = self._c.controlled_joints
        previous = s["command"][joints]
        distance = np.linalg.norm(poses[OBJECT_CHANNEL, :, 3] - goal[OBJECT_CHANNEL, :, 3])
        yaw = abs(float(_yaw_error(poses[OBJECT_CHANNEL, :, :3], goal[OBJECT_CHANNEL, :, :3],
                                   self._normal)))
        if distance < self._c.position_tolerance and yaw < self._c.angle_tolerance:
            s["command"], s["done"] = np.zeros(NUM_JOINTS), True
            state.get_mutable_abstract_state(self._state).set_value(s)
            return
        cost = PushCost(self._c, poses, goal, previous, self._normal, self._tip, self._half,
                        "approach")
        stage = self._stage(poses, cost)
        cost.stage = ("approach", "descend", "push")[stage]
        shifted = np.concatenate([s["plan"][1:], s["plan"][-1:]])
        seeds = np.stack([shifted, np.zeros_like(shifted), self._reach_seed(poses, cost)])
        plan = mppi(self._rollouts, poses, cost, shifted, seeds, self._servo,
                    self._c.noise * self._c.u_max, s["rng"])
        command = np.zeros(NUM_JOINTS)
        command[joints] = plan[0]
        s.update(plan=plan, command=command, stage=stage,
                 steps=[*s["steps"], time.perf_counter() - started])
        state.get_mutable_abstract_state(self._state).set_value(s)


def fingertip_in_hand(plant) -> np.ndarray:
    """The fingertips (``right_gripper``'s origin) in the w2 link's frame: a constant of
    Baxter's kinematics, not of any state."""
    from ..sim.station import arm_instance, arm_link_bodies

    context = plant.CreateDefaultContext()
    hand = arm_link_bodies(plant, arm_instance(plant))[-1].EvalPoseInWorld(context)
    tip = plant.GetBodyByName("right_gripper").EvalPoseInWorld(context)
    return (hand.inverse() @ tip).translation()


class PushServo(Diagram):
    """The learned push servo as one Diagram, to wire into a diagram of one's own.

    Inputs ``point_cloud`` ((3, h, w): the station's ``camera.point_cloud_image``),
    ``goal_point_cloud`` (the goal image's, fixed), and for a +JA net ``joint_angles``
    (``baxter.position_measured``) and ``goal_joint_angles`` (the arm in the goal image).
    Outputs ``velocity_command`` (7, rad/s, to ``baxter.velocity_command``), ``done`` and
    ``stage``. ``net``: an object-scene SE3-Pose-Net (``num_parts`` 9) and its
    ``checkpoint`` (for the training pairs' spacing); ``plant``: the station's, for the
    fingertip offset."""

    def __init__(self, net, checkpoint: dict, station_config, plant,
                 config: PushServoConfig | None = None, precision: str = "auto"):
        super().__init__()
        from ..sim.camera import configured_camera_pose
        from .encoder import PoseEncoder
        from .servo_models import JitteredPoses, LearnedPoses, LearnedTransition

        config = config or PushServoConfig()
        if net.config.family != "sepn" or net.config.num_parts != OBJECT_CHANNEL + 1:
            raise ValueError(f"the push servo needs an object-scene SE3-Pose-Net (num_parts "
                             f"{OBJECT_CHANNEL + 1}: background, 7 links, the object); got "
                             f"a {net.config.kind} with {net.config.num_parts} parts.")
        if station_config.object is None:
            raise ValueError("the push servo pushes the station's object: its config has no "
                             "object: (use diagrams/push.yaml).")
        pair_dt = float(checkpoint["data"]["dt"])
        transition = LearnedTransition(net, pair_dt * config.rate_hz)
        poses = LearnedPoses(net, precision, threads=1)
        self.choice = poses.choice
        if config.pose_jitter > 0:
            poses = JitteredPoses(poses, config.pose_jitter, config.seed)
        X_WC = configured_camera_pose(station_config.camera)
        normal = X_WC[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the table's up, camera frame
        half = 0.5 * float(station_config.object.size[0])
        b = DiagramBuilder()
        encoder = b.AddNamedSystem("encoder", PoseEncoder(poses))
        goal_encoder = b.AddNamedSystem("goal_encoder", PoseEncoder(poses))
        self._mpc = b.AddNamedSystem("push_mpc", PushMPC(transition, config, normal,
                                                         fingertip_in_hand(plant), half))
        b.Connect(encoder.GetOutputPort("poses"), self._mpc.GetInputPort("poses"))
        b.Connect(goal_encoder.GetOutputPort("poses"), self._mpc.GetInputPort("goal_poses"))
        b.ExportInput(encoder.GetInputPort("point_cloud"), "point_cloud")
        b.ExportInput(goal_encoder.GetInputPort("point_cloud"), "goal_point_cloud")
        if net.config.joint_angles:
            b.ExportInput(encoder.GetInputPort("joint_angles"), "joint_angles")
            b.ExportInput(goal_encoder.GetInputPort("joint_angles"), "goal_joint_angles")
        b.ExportOutput(self._mpc.GetOutputPort("joint_velocities"), "velocity_command")
        b.ExportOutput(self._mpc.GetOutputPort("done"), "done")
        b.ExportOutput(self._mpc.GetOutputPort("stage"), "stage")
        b.BuildInto(self)
        self.set_name("push_servo")

    def step_seconds(self, context) -> list[float]:
        """Wall time of each planning step so far (s)."""
        return self._mpc.step_seconds(self.GetSubsystemContext(self._mpc, context))
