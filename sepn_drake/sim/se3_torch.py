"""Batched, differentiable SE(3) in torch.

Transforms are (..., 3, 4) matrices [R | t] (the models' working form) or (..., 4, 4)
homogeneous matrices; a 6-D pose is [t (3), axis-angle (3)]. Axis-angle to rotation is
Rodrigues' formula here (``axis_angle_to_rotation``); the other rotation conversions come
from ``roma`` (unit-quaternion based, stable near 0 and pi); the numpy counterparts
(4x4 arrays, Rodrigues, pose to matrix) are in ``sepn_drake.sim.se3``.
"""

import roma
import torch

# v @ _SKEW is the row-major [v]x, the cross-product matrix of v.
_SKEW = torch.zeros(3, 9)
for _i, _j, _k, _sign in ((0, 5, 7, -1), (1, 6, 2, -1), (2, 1, 3, -1)):
    _SKEW[_i, _j], _SKEW[_i, _k] = _sign, -_sign


def axis_angle_to_rotation(rotvec: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle vectors -> (..., 3, 3) rotation matrices.

    Rodrigues, R = I + a [v]x + b [v]x^2 with a = sin t / t and b = (1 - cos t) / t^2 =
    (sin(t/2) / (t/2))^2 / 2 (t = |v|; no cancellation), Taylor below t = 1e-4 so that
    the gradient is finite at 0: about a dozen tensor ops where roma's rotvec_to_rotmat
    takes ~35, and only ops that ONNX and OpenVINO convert (not sinc)."""
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)[..., None]
    small = theta2 < 1e-8
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    half = torch.where(small, 1 - theta2 / 24, torch.sin(theta / 2) / (theta / 2))
    b = 0.5 * half * half
    K = (rotvec @ _SKEW.to(rotvec)).unflatten(-1, (3, 3))
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)
    # [v]x^2 = v v^T - t^2 I
    return eye + a * K + b * (rotvec[..., :, None] * rotvec[..., None, :] - theta2 * eye)


def rotation_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) axis-angle vectors, angle in [0, pi]."""
    return roma.rotmat_to_rotvec(R)


def rotation_angle_between(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) x (..., 3, 3) -> (...) angle (radians) of the rotation R1^T R2."""
    return roma.rotmat_geodesic_distance(R1, R2)


def pose_to_matrix(pose: torch.Tensor) -> torch.Tensor:
    """(..., 6) poses [t, axis-angle] -> (..., 3, 4) transforms [R | t]."""
    if pose.shape[-1] != 6:
        raise ValueError(f"a pose has 6 numbers [t, axis-angle], got shape {tuple(pose.shape)}")
    R = axis_angle_to_rotation(pose[..., 3:])
    return torch.cat([R, pose[..., :3, None]], dim=-1)


def matrix_to_pose(T: torch.Tensor) -> torch.Tensor:
    """(..., 3, 4) or (..., 4, 4) transforms -> (..., 6) poses [t, axis-angle]."""
    return torch.cat([T[..., :3, 3], rotation_to_axis_angle(T[..., :3, :3])], dim=-1)


def to_homogeneous(T: torch.Tensor) -> torch.Tensor:
    """(..., 3, 4) -> (..., 4, 4), appending the row [0, 0, 0, 1]."""
    bottom = torch.zeros(*T.shape[:-2], 1, 4, dtype=T.dtype, device=T.device)
    bottom[..., 0, 3] = 1
    return torch.cat([T[..., :3, :], bottom], dim=-2)


def compose(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """A B for (..., 3, 4) transforms (broadcasting over the leading axes): apply B, then A."""
    R = A[..., :3, :3] @ B[..., :3, :3]
    t = (A[..., :3, :3] @ B[..., :3, 3:4] + A[..., :3, 3:4])
    return torch.cat([R, t], dim=-1)


def inverse(T: torch.Tensor) -> torch.Tensor:
    """Inverse of (..., 3, 4) rigid transforms."""
    Rt = T[..., :3, :3].transpose(-1, -2)
    return torch.cat([Rt, -Rt @ T[..., :3, 3:4]], dim=-1)


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Applies (B, 3, 4) transforms to (B, 3, N) points."""
    return T[..., :3, :3] @ points + T[..., :3, 3:4]
