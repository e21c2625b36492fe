"""The sensor-to-model resize: a sensor-resolution depth image becomes the model's input.

A depth camera renders (and is noisy) at its own resolution; the network reads a smaller
image. ``area_resize`` averages each ``factor`` x ``factor`` block of sensor pixels over
its *valid* pixels only (a block with none reads as no depth). Averaging the points, not
the depth, keeps every model pixel a point of the surface's mean: it moves with the
block-averaged flow of its sensor pixels, so the ground truth stays exact.

Ground truth at the model's resolution:

* ``points`` (3, h, w): the mean of the block's valid sensor points (0 where none);
* ``parts`` (h, w): the majority part among the valid pixels, ``part_share`` its share;
* ``part_moments`` (P, 4, h, w): per moving part k (1..P: the 7 links, and the object
  where there is one), ``w_k`` = its share of the valid pixels and ``P_k`` = the sum of
  its points over the valid-pixel count. A pair's flow is
  then ``sum_k (R_k - I) P_k + w_k t_k`` (``flow_from_part_moments``): the block average
  of the sensor-resolution flow, exactly, whatever the parts a block mixes.

At ``factor`` 1 this is the one-ray-a-pixel image: points as ``depth_to_xyz``, parts as
rendered, one-hot moments.
"""

from __future__ import annotations

import functools

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from .camera import CameraGeometry, Intrinsics, depth_to_xyz, pixel_rays
from .ground_truth import NUM_PARTS, part_motions


def _block_sums(x: np.ndarray, factor: int, dtype) -> np.ndarray:
    """(C, H, W) -> (C, H/f, W/f): sums over each f x f block, accumulated in ``dtype``
    (one strided slice at a time: several times faster than a reduction over small axes)."""
    C, H, W = x.shape
    x = x.reshape(C * (H // factor), factor, W // factor, factor)
    cols = x[..., 0].astype(dtype)
    for j in range(1, factor):
        cols += x[..., j]
    sums = cols[:, 0].copy()
    for i in range(1, factor):
        sums += cols[:, i]
    return sums.reshape(C, H // factor, W // factor)


def average_points(xyz: np.ndarray, factor: int) -> np.ndarray:
    """(3, H, W) float32 sensor points (0 = none) -> (3, h, w) float32: each block's mean
    over its valid pixels, 0 where it has none. The sums run in float64, where a block's
    float32 values add exactly, so any summation order gives the same image."""
    n = _block_sums((xyz[2] > 0)[None].view(np.uint8), factor, np.int32)[0]
    inv = np.where(n > 0, 1.0 / np.maximum(n, 1), 0.0)
    return (_block_sums(xyz, factor, np.float64) * inv).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _block_index(H: int, W: int, factor: int) -> np.ndarray:
    """(H * W,) the model pixel (block) each sensor pixel falls in: made once per size."""
    rows, cols = np.divmod(np.arange(H * W), W)
    block = (rows // factor) * (W // factor) + cols // factor
    block.flags.writeable = False
    return block


def area_resize(depth: np.ndarray, parts: np.ndarray, sensor: Intrinsics, factor: int,
                rays=None, num_parts: int = NUM_PARTS) -> dict:
    """Sensor depth (H, W, metres; 0 or inf = none) and part ids (H, W) -> the model's
    ``points``, ``parts``, ``part_share`` and ``part_moments`` (module docstring).
    ``rays``: ``pixel_rays(sensor)``, where the caller keeps them. ``num_parts``: the
    moving parts (7 links, 8 with the object)."""
    H, W = sensor.height, sensor.width
    h, w = H // factor, W // factor
    xyz = depth_to_xyz(depth, sensor, rays).reshape(3, -1)  # float32, 0 where no depth
    valid = xyz[2] > 0
    block = _block_index(H, W, factor)
    # One bin per (block, part) over the valid pixels: counts and point sums in one pass.
    key = (block * (num_parts + 1) + np.asarray(parts, np.int64).ravel())[valid]
    bins = h * w * (num_parts + 1)
    counts = np.bincount(key, minlength=bins).reshape(h, w, num_parts + 1)
    sums = np.stack([np.bincount(key, weights=x[valid], minlength=bins) for x in xyz])
    sums = sums.reshape(3, h, w, num_parts + 1)
    n = counts.sum(axis=-1)
    inv = np.where(n > 0, 1.0 / np.maximum(n, 1), 0.0)
    points = average_points(xyz.reshape(3, H, W), factor)  # the servo's path, exactly
    shares = counts * inv[..., None]  # (h, w, P + 1)
    moments = np.concatenate([shares[None, ..., 1:], sums[..., 1:] * inv[..., None]])
    majority = counts.argmax(axis=-1)
    return {"points": points,
            "parts": np.where(n > 0, majority, 0).astype(np.uint8),
            "part_share": shares.max(axis=-1).astype(np.float32),
            "part_moments": np.ascontiguousarray(moments.transpose(3, 0, 1, 2), np.float32)}


def sparse_part_moments(moments: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, K, C, H, W) part moments -> (index, value, offset), their non-zero entries: frame
    f's are rows offset[f]:offset[f+1]; index is the flat (part, pixel) k * H * W + p
    (int32, part k = link k + 1), value the C numbers there (float32). A frame's moments
    are zero at ~95% of the (part, pixel) entries: the flow is computed from these."""
    F, K, C, H, W = moments.shape
    flat = moments.reshape(F, K, C, H * W)
    f, k, p = np.nonzero((flat != 0).any(axis=2))
    index = (k * (H * W) + p).astype(np.int32)
    value = np.ascontiguousarray(flat[f, k, :, p], np.float32)  # (N, C)
    offset = np.zeros(F + 1, np.int64)
    np.cumsum(np.bincount(f, minlength=F), out=offset[1:])
    return index, value, offset


def dense_part_moments(index: np.ndarray, value: np.ndarray, shape) -> np.ndarray:
    """One frame's sparse moments back to the dense (K, C, H, W) array."""
    K, C, H, W = shape
    dense = np.zeros((K, H * W, C), np.float32)
    dense[index // (H * W), index % (H * W)] = value
    return np.ascontiguousarray(dense.transpose(0, 2, 1)).reshape(K, C, H, W)


def flow_from_sparse_moments(index: np.ndarray, value: np.ndarray, image_shape,
                             poses_t: np.ndarray, poses_ts: np.ndarray) -> np.ndarray:
    """(3, H, W) flow t -> t+s from frame t's sparse part moments (``sparse_part_moments``)
    and the link poses at t and t+s: per entry (R_k - I) P + w t_k, summed per pixel."""
    H, W = image_shape
    D = part_motions(poses_t, poses_ts)[1:]  # (P, 4, 4), parts 1..P
    k, pixel = np.divmod(np.asarray(index, np.int64), H * W)
    value = np.asarray(value, np.float64)
    A = D[:, :3, :3] - np.eye(3)
    each = np.einsum("nij,nj->ni", A[k], value[:, 1:]) + D[k, :3, 3] * value[:, :1]
    flow = np.stack([np.bincount(pixel, weights=each[:, i], minlength=H * W)
                     for i in range(3)])
    return flow.reshape(3, H, W).astype(np.float32)


def move_sparse_moments(X: np.ndarray, value: np.ndarray) -> np.ndarray:
    """Sparse moments' values of points moved by the 4x4 transform X (a camera jitter):
    w stays, P becomes R P + t w."""
    w, P = value[:, :1], value[:, 1:]
    moved = P @ X[:3, :3].T + w * X[:3, 3]
    return np.concatenate([w, moved], axis=1).astype(np.float32)


def flow_from_part_moments(moments: np.ndarray, poses_t: np.ndarray,
                           poses_ts: np.ndarray) -> np.ndarray:
    """(3, h, w) flow t -> t+s of the model's points from frame t's ``part_moments`` and the
    link poses at t and t+s: the block average of the sensor-resolution flow."""
    index, value, _ = sparse_part_moments(np.asarray(moments)[None])
    return flow_from_sparse_moments(index, value, moments.shape[-2:], poses_t, poses_ts)


def move_part_moments(X: np.ndarray, moments: np.ndarray) -> np.ndarray:
    """Part moments of points moved by the 4x4 transform X (a camera jitter)."""
    index, value, _ = sparse_part_moments(np.asarray(moments)[None])
    return dense_part_moments(index, move_sparse_moments(X, value), moments.shape)


class AreaResize(LeafSystem):
    """Sensor depth and part images -> the model's images (``area_resize``).

    Inputs ``depth_image`` (ImageDepth32F) and ``part_image`` ((H, W) uint8) at the sensor's
    resolution; outputs at the model's: ``point_cloud_image`` (3, h, w), ``depth_image``
    (ImageDepth32F, z of those points, 0 = none), ``part_image``, ``part_share`` and
    ``part_moments``. The point cloud and depth image read the depth image alone
    (``average_points``): a servo, which reads nothing else, never has the part image (and
    so the sensor's label image) computed. The ground truth runs once per new sensor image
    when one of its ports is evaluated (Drake caches the ``resized`` output they read).
    """

    def __init__(self, geometry: CameraGeometry, num_parts: int = NUM_PARTS):
        super().__init__()
        self.geometry = geometry  # the station's camera geometry (station.camera_geometry)
        self.num_parts = num_parts
        sensor, model = geometry.sensor, geometry.model
        self._sensor, self._factor = sensor, geometry.factor
        h, w = model.height, model.width
        self._depth = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F(sensor.width, sensor.height)))
        self._parts = self.DeclareAbstractInputPort(
            "part_image", AbstractValue.Make(np.zeros((sensor.height, sensor.width), np.uint8)))
        blank = area_resize(np.zeros((sensor.height, sensor.width), np.float32),
                            np.zeros((sensor.height, sensor.width), np.uint8), sensor,
                            self._factor, num_parts=num_parts)
        self._rays = pixel_rays(sensor)
        self._points = self.DeclareAbstractOutputPort(
            "point_cloud_image", lambda: AbstractValue.Make(blank["points"].copy()),
            self._calc_points)
        self._resized = self.DeclareAbstractOutputPort(
            "resized", lambda: AbstractValue.Make(dict(blank)), self._calc)
        for name in ("part_image", "part_share", "part_moments"):
            key = {"part_image": "parts"}.get(name, name)
            self.DeclareAbstractOutputPort(
                name, lambda key=key: AbstractValue.Make(blank[key].copy()),
                lambda context, output, key=key: output.set_value(
                    self._resized.Eval(context)[key]))
        self.DeclareAbstractOutputPort(
            "depth_image", lambda: AbstractValue.Make(ImageDepth32F(w, h)), self._calc_depth)

    def points(self, depth: np.ndarray) -> np.ndarray:
        """The servo's point cloud (3, h, w) of a sensor depth image (H, W)."""
        return average_points(depth_to_xyz(depth, self._sensor, self._rays), self._factor)

    def _calc(self, context, output):
        output.set_value(area_resize(self._depth.Eval(context).data[:, :, 0],
                                     self._parts.Eval(context), self._sensor, self._factor,
                                     self._rays, self.num_parts))

    def _calc_points(self, context, output):
        output.set_value(self.points(self._depth.Eval(context).data[:, :, 0]))

    def _calc_depth(self, context, output):
        output.get_mutable_value().mutable_data[:, :, 0] = self._points.Eval(context)[2]
