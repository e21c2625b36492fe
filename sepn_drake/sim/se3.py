"""Rigid-transform helpers in numpy, batched over leading axes: 4x4 homogeneous matrices,
and axis-angle to (3, 3) rotation / 6-D pose to (3, 4) transform, as in ``se3_torch``."""

from __future__ import annotations

import numpy as np


def inverse(X: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms."""
    R = X[..., :3, :3]
    t = X[..., :3, 3]
    out = np.zeros_like(X)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def relative_motion(X_t: np.ndarray, X_ts: np.ndarray) -> np.ndarray:
    """The camera-frame motion D with D X_t = X_ts, i.e. D = X_ts X_t^-1."""
    return X_ts @ inverse(X_t)


def transform_points(X: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Applies (4, 4) X to (3, ...) points."""
    shape = points.shape
    p = points.reshape(3, -1)
    return (X[:3, :3] @ p + X[:3, 3:4]).reshape(shape)


def from_rigid_transform(X) -> np.ndarray:
    """pydrake RigidTransform -> 4x4 array."""
    return np.asarray(X.GetAsMatrix4())


def nearest_rotation(matrices: np.ndarray) -> np.ndarray:
    """(..., 3, 3) matrices -> the nearest rotation of each (Frobenius norm, by SVD); a
    reflection is no rotation, so the smallest singular direction flips where needed."""
    U, _, Vt = np.linalg.svd(np.asarray(matrices, np.float64))
    flip = np.ones(U.shape[:-1])
    flip[..., 2] = np.sign(np.linalg.det(U @ Vt))
    return np.einsum("...ij,...j,...jl->...il", U, flip, Vt)


def cross_matrices(v: np.ndarray) -> np.ndarray:
    """(..., 3) vectors -> (..., 3, 3) matrices [v]x, with [v]x w = v x w."""
    v = np.asarray(v)
    K = np.zeros(v.shape + (3,), v.dtype)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return K


def axis_angle_to_rotation(v: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle vectors -> (..., 3, 3) rotations, in v's dtype: Rodrigues,
    R = I + a [v]x + b [v]x^2 with a = sin t / t, b = (1 - cos t) / t^2 (t = |v|), written
    with numpy's sinc, which needs no small-angle branch."""
    v = np.asarray(v)
    theta = np.sqrt((v * v).sum(-1))[..., None, None]
    a = np.sinc(theta / np.pi)
    b = 0.5 * np.sinc(theta / (2 * np.pi)) ** 2
    K = cross_matrices(v)
    return np.eye(3, dtype=v.dtype) + a * K + b * (K @ K)


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """(..., 6) poses [t, axis-angle] -> (..., 3, 4) transforms [R | t], in pose's dtype."""
    pose = np.asarray(pose)
    return np.concatenate([axis_angle_to_rotation(pose[..., 3:]), pose[..., :3, None]], -1)
