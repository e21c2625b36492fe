"""Servo models: what the servo optimises in, for each kind of model.

Each has ``inputs`` (the observation entries it reads), ``target_from(goal_observation)``
(the target, made once from what the station shows at the goal) and
``residuals(observation, target, joints)``, which returns r(U) for a batch U of controls
of the controlled joints (rad/s), as numpy (B, m). A residual that can be differentiated
also offers ``r.gradient(scale)`` for the backprop method.

- ``OraclePoseModel``: the true link poses and the arm's kinematics (the upper bound).
- ``LearnedPoseModel``: an SE3-Pose-Net's encoder (pose path) and transition net.
- ``PointSpaceModel``: an SE3-Net or flow net predicting the point cloud, compared with the
  goal points given by ground-truth data association (the paper's baselines).
"""

import numpy as np
import torch

from ..sim.baxter_model import NUM_JOINTS
from ..sim.ground_truth import flow_from_link_poses


def _full_controls(U, joints, dtype=torch.float32) -> torch.Tensor:
    U = torch.as_tensor(np.asarray(U), dtype=dtype)
    full = torch.zeros(len(U), NUM_JOINTS, dtype=dtype)
    full[:, torch.as_tensor(joints)] = U
    return full


class _Precision:
    """The precision a learned servo model runs its convolutions in: "fp32", "bf16"
    (autocast + channels-last; the vector heads and SE(3) stay fp32, as in training), or
    "auto": bf16 where this CPU has bf16 matrix units and the net's control acts through
    fp32 layers only (``control_path_fp32``; the flow net's goes through its decoder, and a
    1e-3 finite difference of its flow drowns in bf16 rounding)."""

    def __init__(self, net, precision: str):
        from ..learning.models import resolve_precision

        auto = precision == "auto"
        precision = resolve_precision(precision)
        if auto and not net.control_path_fp32:
            precision = "fp32"
        self.name = precision
        self.bf16 = precision == "bf16"
        if self.bf16:
            net.to(memory_format=torch.channels_last)

    def __call__(self):
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16)

    def layout(self, points: torch.Tensor) -> torch.Tensor:
        return points.contiguous(memory_format=torch.channels_last) if self.bf16 else points


class _TorchResidual:
    """r(U) for numpy callers, plus the autograd gradient of the error at u = 0."""

    def __init__(self, fn, joints, horizon=1.0):
        self._fn = fn
        self.horizon = horizon
        self._joints = joints

    def __call__(self, U):
        with torch.no_grad():
            return self._fn(_full_controls(U, self._joints)).double().numpy()

    def gradient(self, scale):
        u = torch.zeros(1, len(self._joints), requires_grad=True)
        full = torch.zeros(1, NUM_JOINTS)
        full[:, torch.as_tensor(self._joints)] = u
        r = self._fn(full)[0]
        error = scale * 0.5 * (r.double() ** 2).mean()
        (grad,) = torch.autograd.grad(error, u)
        return r.detach().double().numpy(), grad[0].double().numpy()


class OraclePoseModel:
    """True link poses instead of an encoder; the transition is the arm's kinematics.

    The reference every learned model is measured against: its pose space is the seven
    links' true poses in the camera frame, and the prediction for control u is the
    forward kinematics at q + u dt (a finite-difference kinematic Jacobian).
    """

    inputs = ("joint_angles", "camera_pose")
    reads = "true link poses (joint angles + kinematics)"

    def __init__(self, plant, dt: float):
        from ..sim.station import arm_instance, arm_link_bodies

        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self._instance = arm_instance(plant)
        self._bodies = arm_link_bodies(plant, self._instance)
        self._dt = dt
        self._lower = plant.GetPositionLowerLimits()
        self._upper = plant.GetPositionUpperLimits()

    def link_poses(self, q, X_CW) -> np.ndarray:
        self._plant.SetPositions(self._context, self._instance, q)
        return np.stack([X_CW @ self._plant.EvalBodyPoseInWorld(self._context, b)
                         .GetAsMatrix4() for b in self._bodies])

    def target_from(self, goal: dict):
        return self.link_poses(goal["joint_angles"], goal["X_CW"])[:, :3, :]

    def residuals(self, observation: dict, target, joints):
        q = np.asarray(observation["joint_angles"], float)
        X_CW = observation["X_CW"]

        def r(U):
            out = []
            for u in np.asarray(U):
                q_next = q.copy()
                q_next[joints] += u * self._dt
                q_next = np.clip(q_next, self._lower, self._upper)
                out.append((self.link_poses(q_next, X_CW)[:, :3, :] - target).ravel())
            return np.array(out)

        return r


class LearnedPoseModel:
    """An SE3-Pose-Net: poses from the encoder's pose path, prediction by its transition.

    The residual is D(P_t, u) P_t - P_goal over the K poses' 3x4 matrices. ``runtime``
    runs the pose path on another inference runtime (``sepn_drake.control.runtimes``; "eager" is
    PyTorch itself); the transition stays in PyTorch.
    """

    def __init__(self, net, precision: str = "auto", horizon: float = 1.0,
                 runtime: str = "eager", calibration=None):
        """``horizon``: servo periods between the frames of the model's training pairs
        (its transition predicts that far ahead). ``calibration``: point clouds
        (N, 3, H, W) for runtime "openvino_int8" (``runtimes.pose_encoder``)."""
        from ..sim import se3_torch

        self._se3 = se3_torch
        self.horizon = horizon
        self.net = net.eval()
        self.precision = _Precision(self.net, precision)
        self.runtime = runtime
        self._encode = None
        if runtime != "eager":
            from .runtimes import pose_encoder

            self._encode = pose_encoder(self.net, runtime, self.precision.name,
                                        calibration=calibration)
        self.uses_joint_angles = net.config.joint_angles
        self.inputs = ("point_cloud", "joint_angles") if self.uses_joint_angles \
            else ("point_cloud",)
        self.reads = "depth+joint_angles" if self.uses_joint_angles else "depth"

    @torch.no_grad()
    def poses(self, observation: dict) -> torch.Tensor:
        points = torch.as_tensor(np.asarray(observation["point_cloud"]))[None].float()
        q = None
        if self.uses_joint_angles:
            q = torch.as_tensor(np.asarray(observation["joint_angles"]))[None].float()
        if self._encode is not None:
            return self._encode(points, q)
        with self.precision():  # only the encoder: the transition runs outside autocast
            return self.net.poses(self.precision.layout(points), q).float()

    def target_from(self, goal: dict):
        return self.poses(goal)[0]

    def residuals(self, observation: dict, target, joints):
        poses = self.poses(observation)
        target = torch.as_tensor(target)

        def fn(controls):
            P = poses.expand(len(controls), -1, -1, -1)
            predicted = self._se3.compose(self.net.transition(P, controls), P)
            return (predicted - target).flatten(1)

        return _TorchResidual(fn, joints, self.horizon)


class PointSpaceModel:
    """An SE3-Net or flow net, controlled in point space with ground-truth association.

    The target of each arm pixel of the current frame is where its point is at the goal
    (from the station's link poses, as the paper gives its baselines ground-truth data
    association); the residual is (x_t + predicted flow(u)) - target over those pixels.
    """

    def __init__(self, net, precision: str = "auto"):
        self.net = net.eval()
        self.precision = _Precision(self.net, precision)
        self.uses_joint_angles = net.config.joint_angles
        self.inputs = ("point_cloud", "joint_angles", "part_image", "link_poses")
        self.reads = ("depth+joint_angles" if self.uses_joint_angles else "depth") \
            + " (+ true data association)"

    def target_from(self, goal: dict):
        return np.asarray(goal["link_poses"]).copy()  # association is made per frame

    def residuals(self, observation: dict, target, joints):
        x = np.asarray(observation["point_cloud"], np.float32)
        parts = np.asarray(observation["part_image"])
        goal_points = x + flow_from_link_poses(x, parts, observation["link_poses"], target)
        mask = torch.as_tensor((parts > 0) & (x[2] > 0))
        points = torch.as_tensor(x)[None]
        net_points = self.precision.layout(points)
        goal = torch.as_tensor(goal_points)[:, mask]
        q = torch.as_tensor(np.asarray(observation["joint_angles"], np.float32))[None]

        def fn(controls):
            batch = {"points": net_points.expand(len(controls), -1, -1, -1),
                     "control": controls}
            if self.uses_joint_angles:
                batch["joint_angles"] = q.expand(len(controls), -1)
            with self.precision():
                flow = self.net(batch)["flow"].float()
            predicted = (points + flow)[:, :, mask]
            return (predicted - goal).flatten(1)

        return _TorchResidual(fn, joints, horizon=None)  # its pixels change every frame
