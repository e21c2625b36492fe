"""Pinhole camera geometry shared by the station, the ground truth and the models.

``CameraGeometry.from_config`` is the one place the sensor's and the model's intrinsics are
worked out; everything else is handed them.

Conventions are Drake's: the camera frame C has +x right, +y down, +z forward (optical
axis); pixel (col, row) has its centre at integer coordinates, so a point (x, y, z) in C
lands at col = fx x / z + cx, row = fy y / z + cy. Depth images hold z, not ray length.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.sensors import CameraConfig as DrakeCameraConfig

from ..config import sensor_factor, sensor_size

RENDERER = "vtk_egl"
CLIPPING = (0.05, 20.0)  # near and far clipping planes (m) of the renders


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera's image size and intrinsics (pixels), as plain values: they go into
    shard metadata, checkpoints and data-loader workers."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _resized_intrinsics(camera_config, width: int, height: int) -> Intrinsics:
    """The reference camera's intrinsics resized to width x height. A resize by s maps pixel
    edges, not centres: c' = (c + 0.5) s - 0.5."""
    c = camera_config
    sx = width / c.reference_width
    sy = height / c.reference_height
    return Intrinsics(width=width, height=height,
                      fx=c.reference_focal * sx, fy=c.reference_focal * sy,
                      cx=(c.reference_center[0] + 0.5) * sx - 0.5,
                      cy=(c.reference_center[1] + 0.5) * sy - 0.5)


@dataclasses.dataclass(frozen=True)
class CameraGeometry:
    """The camera's two images, worked out once from the ``CameraConfig``: the sensor's
    (what Drake renders, where the noise lives: the ``sensor.*`` ports) and the model's
    (``camera.*``), each model pixel the area average of a ``factor`` x ``factor`` block of
    sensor pixels (``sim.resize``). A sensor size of 0 is the model's size, factor 1."""

    sensor: Intrinsics
    model: Intrinsics
    factor: int

    @classmethod
    def from_config(cls, camera_config) -> CameraGeometry:
        c = camera_config
        width, height = sensor_size(c)
        return cls(sensor=_resized_intrinsics(c, width, height),
                   model=_resized_intrinsics(c, c.width, c.height),
                   factor=sensor_factor(width, height, c.width, c.height))


def drake_camera_config(camera_config, K: Intrinsics) -> DrakeCameraConfig:
    """The configured depth camera as Drake's ``CameraConfig`` rendering at ``K`` (the
    sensor's intrinsics, ``CameraGeometry.sensor``): its depth range, rate and renderer."""
    c = camera_config
    return DrakeCameraConfig(
        width=K.width, height=K.height,
        focal=DrakeCameraConfig.FocalLength(x=K.fx, y=K.fy), center_x=K.cx, center_y=K.cy,
        clipping_near=CLIPPING[0], clipping_far=CLIPPING[1],
        z_near=c.depth_range[0], z_far=c.depth_range[1],
        fps=c.fps, renderer_name=RENDERER, rgb=False, depth=True, label=True)


def look_at(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 pose X_WC of a camera at ``position`` whose optical axis points at ``target``."""
    p = np.asarray(position, float)
    z = np.asarray(target, float) - p
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("camera up direction is parallel to its line of sight.")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    X = np.eye(4)
    X[:3, :3] = np.stack([x, y, z], axis=1)
    X[:3, 3] = p
    return X


def configured_camera_pose(camera_config) -> np.ndarray:
    """X_WC of the camera as ``camera`` configures it (position, target, up): the pose a
    controller believes (the noisy station jitters the real one)."""
    c = camera_config
    return look_at(c.position, c.target, c.up)


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Pixels with a measured depth (Drake writes 0 for too near and inf for too far)."""
    return np.isfinite(depth) & (depth > 0)


def pixel_rays(K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 x/z and y/z of each pixel's ray: what ``depth_to_xyz`` multiplies z by
    (computed once by a system that converts every frame)."""
    rows, cols = np.indices((K.height, K.width), dtype=np.float32)
    return (cols - K.cx) / K.fx, (rows - K.cy) / K.fy


def depth_to_xyz(depth: np.ndarray, K: Intrinsics, rays=None) -> np.ndarray:
    """(H, W) depth in metres -> (3, H, W) float32 points in the camera frame, 0 where none.
    ``rays``: ``pixel_rays(K)``, where the caller keeps them."""
    depth = np.asarray(depth, dtype=np.float32).reshape(K.height, K.width)
    # Written in place into one array: the servo converts every frame (fewer passes).
    xyz = np.empty((3, K.height, K.width), np.float32)
    z = xyz[2]
    np.copyto(z, depth)
    z[~valid_depth(depth)] = 0.0
    ux, uy = pixel_rays(K) if rays is None else rays
    np.multiply(ux, z, out=xyz[0])
    np.multiply(uy, z, out=xyz[1])
    return xyz


def project(points: np.ndarray, K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(3, ...) camera-frame points -> (col, row) float pixel coordinates (nan if z <= 0)."""
    x, y, z = points[0], points[1], points[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        safe = np.where(z > 0, z, np.nan)
        return K.fx * x / safe + K.cx, K.fy * y / safe + K.cy
