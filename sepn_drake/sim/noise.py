"""The noisy-sensor condition: a structured-light depth model, camera jitter, command noise.

There is no real robot here; the paper's "real" rows are stood in for by a station whose
sensor and actuation are imperfect (``diagrams/noisy.yaml``):

* depth: Gaussian axial noise with sigma_z = a + b (z - z0)^2 (the published Kinect fit
  a = 1.2 mm, b = 1.9 mm/m^2, z0 = 0.4 m), pixels dropped at depth discontinuities (where
  structured-light sensors lose the pattern) and at random;
* camera: a small random pose perturbation, drawn once per trajectory or task;
* commands: the arm receives each velocity command ``command_latency_frames`` frames late,
  with Gaussian noise added.

Ground truth is never perturbed: link poses, part labels and joint angles stay exact, and
the flow of a noisy point is the exact motion of its link applied to it. The functions
below are the model; ``NoisyDepthImage`` and ``NoisyCommandChannel`` apply it inside the
station (``make_station`` adds them when ``noise.enabled``), for recording and servoing
alike. Their noise is drawn from (seed, frame number): a pure function of time and of a
seed held as a parameter in the Context.
"""

from __future__ import annotations

import warnings

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.value import AbstractValue
from pydrake.math import RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.sensors import ImageDepth32F


def depth_sigma(z: np.ndarray, noise_config) -> np.ndarray:
    """Axial noise standard deviation (m) at depth z (m)."""
    c = noise_config
    return c.depth_sigma_base + c.depth_sigma_quadratic * (np.asarray(z) - c.depth_sigma_offset)**2


def depth_edges(depth: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood spans more than ``threshold`` m (or touches no depth)."""
    z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float64)
    padded = np.pad(z, 1, mode="edge")
    H, W = z.shape
    windows = np.stack([padded[r:r + H, c:c + W] for r in range(3) for c in range(3)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-nan windows
        span = np.nanmax(windows, axis=0) - np.nanmin(windows, axis=0)
        has_hole = np.isnan(windows).any(axis=0)
    return np.isfinite(z) & ((span > threshold) | has_hole)


def noisy_depth(depth: np.ndarray, noise_config, rng: np.random.Generator) -> np.ndarray:
    """A noisy copy of a float depth image (m); dropped pixels read 0 (no depth)."""
    c = noise_config
    depth = np.asarray(depth, np.float32)
    ok = np.isfinite(depth) & (depth > 0)
    sigma = depth_sigma(np.where(ok, depth, c.depth_sigma_offset), c)
    out = np.where(ok, depth + sigma * rng.standard_normal(depth.shape), depth)
    drop = depth_edges(depth, c.edge_threshold) & (rng.random(depth.shape) < c.edge_dropout)
    drop |= rng.random(depth.shape) < c.random_dropout
    out = np.where(drop & ok, 0.0, out)
    out = np.where(ok & (out <= 0), 0.0, out)  # noise never makes a negative depth
    return out.astype(np.float32)


def jittered_camera_pose(X_WC: np.ndarray, noise_config, rng: np.random.Generator) -> np.ndarray:
    """X_WC perturbed by a random translation and a random rotation about the camera."""
    c = noise_config
    rotvec = rng.normal(0.0, c.camera_rotation_sigma, 3)
    angle = float(np.linalg.norm(rotvec))
    if angle > 0:
        R = RotationMatrix(AngleAxis(angle, rotvec / angle)).matrix()
    else:
        R = np.eye(3)
    X = np.array(X_WC, float, copy=True)
    X[:3, :3] = X[:3, :3] @ R
    X[:3, 3] += rng.normal(0.0, c.camera_position_sigma, 3)
    return X


class _Seeded(LeafSystem):
    """A LeafSystem whose random draws are seeded by a numeric parameter (an integer below
    2^53, exact in a double), so one built station serves many seeds."""

    def __init__(self, seed: int):
        super().__init__()
        self._seed = self.DeclareNumericParameter(BasicVector([float(seed)]))

    def seed(self, context) -> int:
        return int(context.get_numeric_parameter(self._seed).GetAtIndex(0))

    def set_seed(self, context, seed: int) -> None:
        if not 0 <= int(seed) < 2**53:
            raise ValueError(f"a noise seed must be an integer in [0, 2^53), got {seed}.")
        context.get_mutable_numeric_parameter(self._seed).SetAtIndex(0, float(int(seed)))


class NoisyDepthImage(_Seeded):
    """Depth -> depth as a structured-light sensor reads it (``noisy_depth``), drawn from
    (seed, frame number at the camera rate): a re-evaluation gives the same image."""

    def __init__(self, intrinsics, noise_config, fps: float, seed: int):
        super().__init__(seed)
        self._noise, self._fps = noise_config, fps
        blank = ImageDepth32F(intrinsics.width, intrinsics.height)
        self._depth = self.DeclareAbstractInputPort("depth_image", AbstractValue.Make(blank))
        self.DeclareAbstractOutputPort("depth_image", lambda: AbstractValue.Make(blank),
                                       self._calc)

    def _calc(self, context, output):
        frame = int(round(context.get_time() * self._fps))
        rng = np.random.default_rng([self.seed(context), frame])
        image = output.get_mutable_value()
        image.mutable_data[:, :, 0] = noisy_depth(self._depth.Eval(context).data[:, :, 0],
                                                  self._noise, rng)


class NoisyCommandChannel(_Seeded):
    """Velocity commands reach the arm ``command_latency_frames`` camera frames late, with
    Gaussian noise drawn from (seed, frame): the queue of commands in flight is discrete
    state, updated at the start of every frame."""

    def __init__(self, noise_config, fps: float, seed: int, n: int):
        super().__init__(seed)
        self._n, self._fps = n, fps
        self._sigma = noise_config.velocity_noise_sigma
        self._latency = noise_config.command_latency_frames
        self._command = self.DeclareVectorInputPort("velocity_command", n)
        # After the update of frame k the queue holds u_{k-L} .. u_k; u_{k-L} reaches the arm.
        self._queue = self.DeclareDiscreteState((self._latency + 1) * n)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / fps, 0.0, self._shift)
        self.DeclareVectorOutputPort("velocity_command", n, self._calc)

    def clear(self, context) -> None:
        """No command in flight."""
        context.get_mutable_discrete_state(self._queue).SetFromVector(
            np.zeros((self._latency + 1) * self._n))

    def command_in_frame(self, context, frame: int) -> np.ndarray:
        """What reaches the arm during camera frame ``frame``, read at the frame's start
        with its command on the input port (before the frame's queue update)."""
        if self._latency:
            u = context.get_discrete_state(self._queue).get_value()[self._n:2 * self._n]
        else:
            u = self._command.Eval(context)
        return self._noisy(context, u, frame)

    def _noisy(self, context, u, frame: int) -> np.ndarray:
        if self._sigma > 0:
            rng = np.random.default_rng([self.seed(context), frame])
            u = u + rng.normal(0, self._sigma, self._n)
        return u

    def _shift(self, context, discrete_state):
        queue = context.get_discrete_state(self._queue).get_value().reshape(-1, self._n)
        u = self._command.Eval(context)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"baxter.velocity_command holds a non-finite value {u.tolist()}; "
                             "send finite joint velocities (rad/s).")
        queue = np.vstack([queue[1:], u[None]])
        discrete_state.get_mutable_vector(self._queue).set_value(queue.ravel())

    def _calc(self, context, output):
        if self._latency:
            u = context.get_discrete_state(self._queue).get_value()[:self._n]
        else:
            u = self._command.Eval(context)
        frame = int(np.floor(context.get_time() * self._fps + 1e-9))
        output.SetFromVector(self._noisy(context, u, frame))
