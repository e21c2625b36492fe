"""The models a servo runs, without Drake: pose paths and the transitions that predict one
servo period ahead.

- ``LearnedPoses``: an SE3-Pose-Net's pose path (encoder + pose head, no mask decoder) on a
  runtime and precision: point cloud (+ joint angles) -> poses (K, 3, 4).
- ``LearnedTransition``: its transition net; residual D(P, u) P - P_goal (the net in NumPy:
  ``NumpyTransition``).
- ``KinematicTransition``: the oracle's: the arm's true kinematics applied to the links'
  true poses.
- ``PointSpaceModel``: an SE3-Net or flow net predicting the point cloud, compared with the
  goal points given by ground-truth data association (the paper's baselines).

Each ``residuals(...)`` returns r(U) for a batch U (B, len(joints)) of controls of the
controlled joints (rad/s), as numpy (B, m). ``r.horizon`` is how many servo periods ahead
it predicts (None: residuals not comparable step to step, which rests the model monitor);
a residual that can be differentiated also offers ``r.gradient(scale)`` for backprop.
"""

import zlib

import numpy as np
import torch
import torch.nn as nn

from ..config import NUM_JOINTS, RIGHT_ARM_JOINTS
from ..sim import se3
from ..sim.ground_truth import flow_from_link_poses
from ..sim.station import arm_instance, arm_link_bodies
from . import precision_choice
from .runtimes import Precision, pose_encoder


def point_cloud_problem(points: np.ndarray) -> str:
    """Why a point cloud (3, H, W) cannot be servoed on, or ''."""
    if not np.all(np.isfinite(points)):
        return "the point cloud holds NaN or infinite values"
    if not np.any(points[2] > 0):
        return "the point cloud has no depth anywhere"
    return ""


def _full_controls(U, joints) -> np.ndarray:
    # In numpy: on a (7, 7) array its ops cost a microsecond, torch's index_put tens.
    U = np.asarray(U)
    full = np.zeros((len(U), NUM_JOINTS), np.float32)
    full[:, joints] = U
    return full


class _TorchResidual:
    """r(U) for numpy callers, plus the autograd gradient of the error at u = 0.
    ``numpy_fn``, where given, computes r(U) for the calls (the same function as ``fn``,
    without torch's per-op cost); ``fn`` then serves the gradient only."""

    def __init__(self, fn, joints, horizon=1.0, numpy_fn=None):
        self._fn = fn
        self._numpy_fn = numpy_fn
        self.horizon = horizon
        self._joints = joints

    def __call__(self, U):
        full = _full_controls(U, self._joints)
        if self._numpy_fn is not None:
            return self._numpy_fn(full).astype(np.float64)
        # inference_mode, not no_grad: ~10% off the servo step (no autograd bookkeeping
        # at all); nothing it makes leaves as a tensor.
        with torch.inference_mode():
            return self._fn(torch.from_numpy(full)).double().numpy()

    def gradient(self, scale):
        u = torch.zeros(1, len(self._joints), requires_grad=True)
        full = torch.zeros(1, NUM_JOINTS)
        full[:, torch.as_tensor(self._joints)] = u
        r = self._fn(full)[0]
        error = scale * 0.5 * (r.double() ** 2).mean()
        (grad,) = torch.autograd.grad(error, u)
        return r.detach().double().numpy(), grad[0].double().numpy()


class LearnedPoses:
    """An SE3-Pose-Net's pose path: point cloud (3, H, W) (+ joint angles for a +JA net) ->
    the K parts' poses (K, 3, 4), float32 numpy, in the camera frame.

    ``runtime`` runs it on another inference runtime (``sepn_drake.control.runtimes``;
    "eager" is PyTorch itself); ``calibration``: point clouds (N, 3, H, W) for
    "openvino_int8". ``precision`` "auto" is the one faster on this CPU for this net on
    ``runtime`` at ``threads`` (default torch's now), measured at load where bf16 units
    exist (``precision_choice``); ``self.choice`` says what was chosen and why.
    """

    def __init__(self, net, precision: str = "auto", runtime: str = "eager",
                 calibration=None, threads: int | None = None):
        self.net = net.eval()
        self.choice = _servo_choice(net, precision, runtime, threads, "poses")
        self.precision = Precision(self.net, self.choice.used)
        self.joint_angles = net.config.joint_angles
        self.num_poses = net.config.num_parts
        self.image_shape = (net.config.height, net.config.width)
        # Every runtime, eager included, is built on the net's weights now (eager fp32
        # folds BatchNorm into its convolutions): build a new LearnedPoses after training.
        self._encode = pose_encoder(self.net, runtime, self.precision.name,
                                    calibration=calibration)

    @torch.inference_mode()  # as _TorchResidual: the poses leave as numpy
    def __call__(self, points, joint_angles=None) -> np.ndarray:
        points = torch.as_tensor(np.asarray(points))[None].float()
        q = None
        if self.joint_angles:
            q = torch.as_tensor(np.asarray(joint_angles))[None].float()
        return self._encode(points, q)[0].numpy()


def _servo_choice(net, precision: str, runtime: str, threads: int | None, what: str):
    """``precision_choice.choose`` for ``net``'s servo call ``what`` ("poses", "flow")."""
    if precision != "auto":  # nothing to time: no key, no timer
        return precision_choice.choose(precision, net.control_path_fp32, "", dict)
    threads = threads or torch.get_num_threads()
    timer = (precision_choice.pose_path_timer(net, runtime, threads) if what == "poses"
             else precision_choice.flow_timer(net, threads))
    return precision_choice.choose(precision, net.control_path_fp32,
                                   precision_choice.cache_key(net, runtime, threads, what),
                                   timer, runtime=runtime)


class JitteredPoses:
    """A pose path's poses plus Gaussian noise of std ``scale``: how much a servo's outcome
    depends on its encoder's last bits (``ServoConfig.pose_jitter``). The noise is a
    function of ``seed`` and the input frame alone, so a run stays deterministic and
    holds no state outside its Context."""

    def __init__(self, poses, scale: float, seed: int = 0):
        self.poses, self.scale, self.seed = poses, float(scale), int(seed)
        self.choice = getattr(poses, "choice", None)
        self.joint_angles = poses.joint_angles
        self.num_poses = poses.num_poses
        self.image_shape = poses.image_shape

    def __call__(self, points, joint_angles=None) -> np.ndarray:
        P = self.poses(points, joint_angles)
        frame = zlib.crc32(np.ascontiguousarray(points, np.float32).tobytes())
        noise = np.random.default_rng([self.seed, frame]).standard_normal(P.shape)
        return (P + self.scale * noise).astype(P.dtype)


class GoalRelativeGoal:
    """The goal a servo steers to, from a goal-relative estimator
    (``learning.goal_relative``) that reads the current and the goal depth together.

    ``__call__(points, goal_points, poses, goal_poses)`` -> (goal (K, 3, 4), share):
    near the goal (the estimator's joint offsets all within ``near_deg``) the goal is the
    current poses moved by the estimated difference of each link (w2's link with w1's, as
    the servo holds w2; a background channel before the links stays where it is); beyond
    ``far_deg`` it is ``goal_poses``, the encoder's poses of the goal image; in between a
    blend. ``share`` is the estimate's weight (0..1). The
    estimator runs in fp32 eager: one small net a step."""

    def __init__(self, net, near_deg: float = 2.0, far_deg: float = 4.0, links: int = 4):
        self.net = net.eval()
        self.near_deg, self.far_deg = float(near_deg), float(far_deg)
        # The links s0.. whose estimate is used; the others keep the goal image's poses
        # (where the estimator does not resolve their joints: goal_relative.links).
        self.links = int(links)
        self.image_shape = (net.config.height, net.config.width)

    @torch.inference_mode()
    def difference(self, points, goal_points) -> tuple:
        """Goal minus current, per link s0..w1: positions dp (6, 3) m and rotation vectors
        (6, 3) rad (camera frame), and the joint offsets dq (6,) degrees."""
        z = torch.as_tensor(np.asarray(points)[2])[None].float()
        zg = torch.as_tensor(np.asarray(goal_points)[2])[None].float()
        out = self.net(z, zg)[0].double().numpy()
        links = out[:36].reshape(6, 6)
        return links[:, :3] / 100.0, np.radians(links[:, 3:]), out[36:]

    def estimate(self, points, goal_points) -> tuple:
        """``difference`` with the rotations as matrices: dp (6, 3), dR (6, 3, 3), dq (6,)."""
        dp, rotvec, dq = self.difference(points, goal_points)
        return dp, se3.axis_angle_to_rotation(rotvec), dq

    @classmethod
    def throughout(cls, net) -> "GoalRelativeGoal":
        """The estimate used at every distance, for every link (timings)."""
        return cls(net, near_deg=1e9, far_deg=2e9, links=6)

    def share(self, dq_deg: np.ndarray) -> float:
        far = float(np.abs(dq_deg).max())
        if far <= self.near_deg:
            return 1.0
        return float(np.clip((self.far_deg - far) / (self.far_deg - self.near_deg), 0, 1))

    def __call__(self, points, goal_points, poses, goal_poses) -> tuple:
        dp, dR, dq = self.estimate(points, goal_points)
        share = self.share(dq)
        if share == 0.0:
            return np.asarray(goal_poses, np.float32), 0.0
        P = np.asarray(poses, np.float64)
        # An SE3-Pose-Net's pose channels are the background's, then the links s0..w2: the
        # background keeps its current pose (nothing to servo there).
        first = len(P) - NUM_JOINTS
        if first < 0:
            raise ValueError(f"the goal-relative estimator moves the {NUM_JOINTS} links' poses; "
                             f"these poses have {len(P)} channels")
        # Each pose's origin moves by its link origin's estimated change: exact for a pose
        # at its link's origin (the grounded channels are), a few mm off at 2 degrees for
        # one elsewhere on the link; at the goal the change is zero either way.
        moved = P.copy()
        links = slice(first, first + len(dp))
        moved[links, :, :3] = dR @ P[links, :, :3]
        moved[links, :, 3] = P[links, :, 3] + dp
        # w2's link (past w1) moves rigidly with w1 while the servo holds w2: T' = dT_w1 T,
        # with dT_w1 taking the current w1 pose to its estimated goal pose.
        w1 = first + len(dp) - 1
        for k in range(w1 + 1, len(P)):
            moved[k, :, :3] = dR[-1] @ P[k, :, :3]
            moved[k, :, 3] = moved[w1, :, 3] + dR[-1] @ (P[k, :, 3] - P[w1, :, 3])
        if self.links < len(dp):  # the links past them keep the goal image's poses
            moved[first + self.links:] = np.asarray(goal_poses, np.float64)[first + self.links:]
        goal = share * moved + (1.0 - share) * np.asarray(goal_poses, np.float64)
        return goal.astype(np.float32), share


def _numpy_layers(sequential: nn.Sequential) -> list:
    """An ``mlp``'s layers as numpy float32: ("linear", W^T, b) and ("prelu", slope)."""
    layers = []
    for m in sequential:
        w = m.weight.detach().float().numpy().copy()
        if isinstance(m, nn.Linear):
            layers.append(("linear", w.T.copy(), m.bias.detach().float().numpy().copy()))
        elif isinstance(m, nn.PReLU):
            layers.append(("prelu", w))
        else:
            raise ValueError(f"an mlp holds Linear and PReLU layers, not {type(m).__name__}")
    return layers


def _run_layers(layers, x: np.ndarray) -> np.ndarray:
    for kind, a, *b in layers:
        x = x @ a + b[0] if kind == "linear" else np.where(x >= 0, x, a * x)
    return x


class NumpyTransition:
    """An eval-mode ``PoseTransition`` in NumPy float32 for inference, on its weights at
    build time. A servo step's calls are some thirty ops on a handful of rows: ~5-10 us
    each in torch, ~1-2 us in numpy (a batch-7 rollout 85 us against 250). The first output
    layer is split into its pose-embedding and control columns, so that the poses' share is
    computed once a step (``embed_poses``) for every control tried (``deltas``), and the
    controls' share once for every step of a batch of trajectories (``control_terms``);
    ``moved`` is the whole step for a batch of poses (the planner's rollouts)."""

    def __init__(self, transition: nn.Module):
        self.poses = _numpy_layers(transition.poses)
        self.control = _numpy_layers(transition.control)
        (_, W, b), *self.out = _numpy_layers(transition.out)  # mlp: a Linear first
        half = W.shape[0] // 2  # the input is [pose embedding, control embedding]
        self._W_poses, self._b, self._W_control = W[:half], b, W[half:]

    def embed_poses(self, poses: np.ndarray) -> np.ndarray:
        """(B, K, 3, 4) or (K, 3, 4) poses -> their term of the first output layer (B or
        1, width)."""
        P = np.asarray(poses, np.float32)
        e = _run_layers(self.poses, P.reshape(-1, P.shape[-3] * 12))
        return e @ self._W_poses + self._b

    def control_terms(self, controls: np.ndarray) -> np.ndarray:
        """(N, 7) controls -> their term of the first output layer (N, width): the poses do
        not enter it."""
        c = _run_layers(self.control, np.asarray(controls, np.float32))
        return c @ self._W_control

    def deltas(self, embedded: np.ndarray, controls: np.ndarray, terms=None) -> np.ndarray:
        """(B, K, 3, 4) deltas D for (B, 7) controls (or their ``control_terms``) from
        ``embed_poses``' output."""
        terms = self.control_terms(controls) if terms is None else terms
        x = _run_layers(self.out, terms + embedded).reshape(len(terms), -1, 6)
        return se3.pose_to_matrix(x)

    def moved(self, poses: np.ndarray, controls: np.ndarray, terms=None) -> np.ndarray:
        """D(P, u) P (B, K, 3, 4) float32 for poses (B, K, 3, 4), or (K, 3, 4) for all, and
        controls (B, 7) (or their ``control_terms``): the transition's step (as
        ``se3_torch.compose``)."""
        P = np.asarray(poses, np.float32)
        D = self.deltas(self.embed_poses(P), controls, terms)
        moved = D[..., :3] @ P
        moved[..., 3] += D[..., 3]
        return moved


class LearnedTransition:
    """An SE3-Pose-Net's transition net: r(u) = D(P_t, u) P_t - P_goal over the K poses'
    3x4 matrices. ``horizon``: servo periods between the frames of the net's training pairs
    (its transition predicts that far ahead)."""

    def __init__(self, net, horizon: float = 1.0):
        self.net = net.eval()
        self.horizon = horizon
        self.num_poses = net.config.num_parts
        # The residuals' calls run on the net's weights at build time (a NumpyTransition):
        # build a new LearnedTransition after training.
        self._numpy = NumpyTransition(self.net.transition)

    def residuals(self, poses, goal_poses, joints):
        transition = self.net.transition
        # The poses' branch of the transition, once for every control the step tries (the
        # finite-difference batch, the monitor's): the residuals differentiate in u only.
        # D P as one matmul with P's homogeneous form (se3_torch.compose takes six ops).
        P = np.asarray(poses, np.float32)
        P_h = np.concatenate([P, np.broadcast_to(np.float32([[[0, 0, 0, 1]]]),
                                                 (len(P), 1, 4))], axis=1)
        goal = np.asarray(goal_poses, np.float32)
        embedded = self._numpy.embed_poses(P)

        def numpy_fn(controls):
            return (self._numpy.deltas(embedded, controls) @ P_h - goal).reshape(
                len(controls), -1)

        def fn(controls):  # the same in torch, for the gradient (the backprop method)
            with torch.no_grad():
                embedded = transition.embed_poses(torch.from_numpy(P)[None])
            deltas = transition.deltas(embedded, controls)
            return (deltas @ torch.from_numpy(P_h) - torch.from_numpy(goal)).flatten(1)

        return _TorchResidual(fn, joints, self.horizon, numpy_fn)

    def rollout(self, poses, controls, periods: float = 1.0) -> np.ndarray:
        """The poses ``periods`` servo periods ahead (the transition's step scaled from its
        horizon) for each of the controls (B, 7), on the ``NumpyTransition`` (the torch
        net's poses to ~1e-6, ``tests/control/test_servo_fast_path.py``): the planner's
        rollouts, dozens of sequential calls a period, each a torch call's
        overhead (1-2 ms) in torch and a few batched matmuls here. ``poses`` (K, 3, 4):
        the same poses for every control, embedded once."""
        return self._rollout(poses, controls, None, periods)

    def trajectories(self, poses, controls, periods: float = 1.0) -> np.ndarray:
        """X (B, H, K, 3, 4): the poses after each control of the sequences (B, H, 7), from
        the same poses (K, 3, 4), each step ``rollout``'s: the controls' share of the net
        for every step at once (it does not depend on the poses), then one pose step per
        planned step."""
        B, H = controls.shape[:2]
        terms = self._numpy.control_terms(np.reshape(controls, (B * H, -1)))
        terms = terms.reshape(B, H, -1)
        X = np.empty((B, H, *np.shape(poses)))
        x = poses
        for t in range(H):
            x = X[:, t] = self._rollout(x, None, terms[:, t], periods)
        return X

    def _rollout(self, poses, controls, terms, periods: float) -> np.ndarray:
        P = np.asarray(poses, np.float32)
        moved = self._numpy.moved(P, controls, terms).astype(np.float64)
        P = P.astype(np.float64)
        return P + (moved - P) * (periods / self.horizon)


class KinematicTransition:
    """The oracle's transition: the arm's true kinematics, in pose space.

    Joint k turned by u_k dt moves link k and every link after it. From the links' current
    poses P in the camera frame alone (no joint angles needed):
    P'_k = P'_{k-1} (P_{k-1}^-1 P_k) T_k(u_k dt), with T_k the rotation about joint k's
    axis in link k's frame and P'_{-1} P_{-1}^-1 = I (the arm mount does not move). Joint
    limits are not modelled: the station's velocity integrator clamps the commands.
    """

    horizon = 1.0
    num_poses = NUM_JOINTS

    def __init__(self, plant, dt: float):
        instance = arm_instance(plant)
        self._dt = dt
        axes, X_BM = [], []
        parent = None
        for name, body in zip(RIGHT_ARM_JOINTS, arm_link_bodies(plant, instance),
                              strict=True):
            joint = plant.GetJointByName(name, instance)
            if joint.type_name() != "revolute" or \
                    (parent is not None and joint.parent_body().index() != parent.index()):
                raise ValueError(f"KinematicTransition needs the arm as a chain of revolute "
                                 f"joints s0..w2; {name} is {joint.type_name()} on "
                                 f"{joint.parent_body().name()}")
            axes.append(joint.revolute_axis())
            X_BM.append(joint.frame_on_child().GetFixedPoseInBodyFrame().GetAsMatrix4())
            parent = body
        # Rodrigues in the parent body's frame: X_BM R(a, t) X_MB = [R', (I - R') p_BM]
        # with R' = I + sin t [a']x + (1 - cos t) [a']x^2, a' = R_BM a (3x4 maths: the
        # planner's rollouts call this hundreds of times a period).
        X_BM = np.asarray(X_BM)
        axes_B = np.einsum("kij,kj->ki", X_BM[:, :3, :3], np.asarray(axes, float))
        self._K = se3.cross_matrices(axes_B)
        self._K2 = self._K @ self._K
        self._p_BM = X_BM[:, :3, 3]

    def turn_batch(self, poses: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """(B, 7, 3, 4) link poses after each of the (B, 7, 3, 4) poses has its joints
        turned by the (B, 7) ``angles`` (rad)."""
        return self.predict_batch(poses, angles, 1.0 / self._dt)

    def predict_batch(self, poses: np.ndarray, controls: np.ndarray,
                      periods: float = 1.0) -> np.ndarray:
        """(B, 7, 3, 4) link poses ``periods`` periods after each of the (B, 7, 3, 4) poses
        under its (B, 7) controls (the planner's rollouts)."""
        poses = np.asarray(poses, float)
        R, p = poses[..., :3], poses[..., 3]
        angles = (np.asarray(controls, float) * self._dt * periods)[..., None, None]
        R_T = np.eye(3) + np.sin(angles) * self._K + (1 - np.cos(angles)) * self._K2
        p_T = self._p_BM - (R_T @ self._p_BM[:, :, None])[..., 0]
        # M_k = P_{k-1}^-1 P_k T_k (P_{-1} = I: the mount does not move).
        R_rel, p_rel = R.copy(), p.copy()
        R_back = np.swapaxes(R[:, :-1], -1, -2)
        R_rel[:, 1:] = R_back @ R[:, 1:]
        p_rel[:, 1:] = (R_back @ (p[:, 1:] - p[:, :-1])[..., None])[..., 0]
        R_M = R_rel @ R_T
        p_M = (R_rel @ p_T[..., None])[..., 0] + p_rel
        out = np.empty(poses.shape)
        out[:, 0, :, :3], out[:, 0, :, 3] = R_M[:, 0], p_M[:, 0]
        for k in range(1, poses.shape[1]):  # P'_k = P'_{k-1} M_k
            R_prev = out[:, k - 1, :, :3]
            out[:, k, :, :3] = R_prev @ R_M[:, k]
            out[:, k, :, 3] = (R_prev @ p_M[:, k, :, None])[..., 0] + out[:, k - 1, :, 3]
        return out

    def rollout(self, poses, controls, periods: float = 1.0) -> np.ndarray:
        """``predict_batch`` (already NumPy): the residuals' and the planner's rollouts;
        ``poses`` (K, 3, 4): the same poses for every control."""
        poses = np.asarray(poses, float)
        if poses.ndim == 3:
            poses = np.broadcast_to(poses, (len(controls), *poses.shape))
        return self.predict_batch(poses, controls, periods)

    def residuals(self, poses, goal_poses, joints):
        def r(U):
            U = np.asarray(U, float)
            controls = np.zeros((len(U), NUM_JOINTS))
            controls[:, joints] = U
            predicted = self.rollout(poses, controls)
            return (predicted - goal_poses).reshape(len(U), -1)

        return r


class PointSpaceModel:
    """An SE3-Net or flow net, controlled in point space with ground-truth association.

    The target of each arm pixel of the current frame is where its point is at the goal
    (from the station's link poses now and at the goal, as the paper gives its baselines
    ground-truth data association); the residual is (x_t + predicted flow(u)) - target
    over those pixels.
    """

    def __init__(self, net, precision: str = "auto", threads: int | None = None):
        self.net = net.eval()
        # "auto": as LearnedPoses' (fp32 for the flow nets by rule), timed on the forward.
        self.choice = _servo_choice(net, precision, "eager", threads, "flow")
        self.precision = Precision(self.net, self.choice.used)
        self.joint_angles = net.config.joint_angles
        self.image_shape = (net.config.height, net.config.width)

    def residuals(self, points, part_image, link_poses, goal_link_poses, joint_angles,
                  joints):
        """``joint_angles`` is read only by a +JA net (None for the others)."""
        x = np.asarray(points, np.float32)
        parts = np.asarray(part_image)
        goal_points = x + flow_from_link_poses(x, parts, link_poses, goal_link_poses)
        mask = torch.as_tensor((parts > 0) & (x[2] > 0))
        cloud = torch.as_tensor(x)[None]
        net_points = self.precision.layout(cloud)
        goal = torch.as_tensor(goal_points)[:, mask]
        q = None
        if self.joint_angles:
            q = torch.as_tensor(np.asarray(joint_angles, np.float32))[None]

        def fn(controls):
            batch = {"points": net_points.expand(len(controls), -1, -1, -1),
                     "control": controls}
            if q is not None:
                batch["joint_angles"] = q.expand(len(controls), -1)
            with self.precision():
                flow = self.net(batch)["flow"].float()
            predicted = (cloud + flow)[:, :, mask]
            return (predicted - goal).flatten(1)

        return _TorchResidual(fn, joints, horizon=None)  # its pixels change every frame

