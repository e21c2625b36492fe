"""The noisy-sensor condition: a structured-light depth model, camera jitter, command noise.

There is no real robot here; the paper's "real" rows are stood in for by a station whose
sensor and actuation are imperfect (``diagrams/noisy.yaml``):

* depth: Gaussian axial noise with sigma_z = a + b (z - z0)^2 (the published Kinect fit
  a = 1.2 mm, b = 1.9 mm/m^2, z0 = 0.4 m), pixels dropped at depth discontinuities (where
  structured-light sensors lose the pattern) and at random;
* camera: a small random pose perturbation, drawn once per trajectory;
* commands: the arm receives each velocity command ``command_latency_frames`` frames late,
  with Gaussian noise added.

Ground truth is never perturbed: link poses, part labels and joint angles stay exact, and
the flow of a noisy point is the exact motion of its link applied to it. The same
functions drive the noisy condition in servoing.
"""

from __future__ import annotations

import collections
import warnings

import numpy as np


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
    from pydrake.math import RotationMatrix

    c = noise_config
    rotvec = rng.normal(0.0, c.camera_rotation_sigma, 3)
    angle = float(np.linalg.norm(rotvec))
    if angle > 0:
        from pydrake.common.eigen_geometry import AngleAxis

        R = RotationMatrix(AngleAxis(angle, rotvec / angle)).matrix()
    else:
        R = np.eye(3)
    X = np.array(X_WC, float, copy=True)
    X[:3, :3] = X[:3, :3] @ R
    X[:3, 3] += rng.normal(0.0, c.camera_position_sigma, 3)
    return X


class CommandChannel:
    """Delays velocity commands by ``command_latency_frames`` frames and adds noise.

    ``send(u)`` takes the command of this frame and returns the one that reaches the arm
    now (zeros until the first command has travelled through).
    """

    def __init__(self, noise_config, num_joints: int, rng: np.random.Generator):
        self._enabled = noise_config.enabled
        self._latency = noise_config.command_latency_frames if self._enabled else 0
        self._sigma = noise_config.velocity_noise_sigma if self._enabled else 0.0
        self._n = num_joints
        self._rng = rng
        self.reset()

    def reset(self) -> None:
        self._queue = collections.deque([np.zeros(self._n)] * self._latency)

    def send(self, u: np.ndarray) -> np.ndarray:
        self._queue.append(np.asarray(u, float).copy())
        applied = self._queue.popleft()
        if self._sigma > 0:
            applied = applied + self._rng.normal(0.0, self._sigma, self._n)
        return applied
