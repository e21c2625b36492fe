"""Ground truth from kinematics: part ids, 3D flow and visibility, for any pair of frames.

This is the one implementation used by the station, the recorder, the dataset and the
evaluation. Inputs are what the station outputs and the recorder stores: the XYZ image
(3, H, W) in the camera frame, the part-id image (H, W) (0 background, 1..7 the right-arm
links s0..w2, hand and gripper merged into w2) and the seven link poses in the camera frame
(7, 4, 4), with the object as part 8 and its pose after the links' where the scene has one
(``OBJECT_PART``). A pixel of part k moves with D_k = X_k(t+s) X_k(t)^-1; background stays put.
"""

from __future__ import annotations

import numpy as np

from .baxter_model import PART_NAMES
from .camera import Intrinsics, project
from .se3 import relative_motion

NUM_PARTS = len(PART_NAMES)  # right-arm links; part id 0 is the background
OBJECT_PART = NUM_PARTS + 1  # the movable object's part id, in a scene that has one


def part_names(has_object: bool) -> tuple[str, ...]:
    """The moving parts, by part id 1..: the arm's links, then the object where there is one."""
    return PART_NAMES + (("object",) if has_object else ())


def part_ids_from_labels(label: np.ndarray, label_to_part: np.ndarray) -> np.ndarray:
    """Label image (render labels = body indices) -> part ids (uint8, 0 = background)."""
    label = np.asarray(label).reshape(label.shape[0], label.shape[1]).astype(np.int64)
    inside = (label >= 0) & (label < len(label_to_part))
    return np.where(inside, label_to_part[np.clip(label, 0, len(label_to_part) - 1)],
                    0).astype(np.uint8)


def part_motions(poses_t: np.ndarray, poses_ts: np.ndarray) -> np.ndarray:
    """(P + 1, 4, 4) motions indexed by part id: identity for background, D_k for part k
    (P poses: the seven links, and the object's pose after them where there is one)."""
    D = np.empty((len(poses_t) + 1, 4, 4))
    D[0] = np.eye(4)
    D[1:] = relative_motion(np.asarray(poses_t, float), np.asarray(poses_ts, float))
    return D


def flow_from_link_poses(points_t: np.ndarray, part_ids_t: np.ndarray,
                         poses_t: np.ndarray, poses_ts: np.ndarray) -> np.ndarray:
    """Per-pixel 3D flow (3, H, W), camera frame, metres, from frame t to frame t+s.

    Background pixels and pixels without depth have exactly zero flow.
    """
    D = part_motions(poses_t, poses_ts)
    P = len(D) - 1
    points_t = np.asarray(points_t, np.float32)
    ids = np.where(points_t[2] > 0, part_ids_t, 0).ravel()
    flow = np.zeros_like(points_t)
    # The arm pixels grouped by part with one stable sort (not a full-image mask per part):
    # each pixel gets the same arithmetic as before, in float64.
    order = np.argsort(ids, kind="stable")
    ends = np.cumsum(np.bincount(ids, minlength=P + 1))
    points = points_t.reshape(3, -1)
    out = flow.reshape(3, -1)
    for k in range(1, P + 1):  # a loop over parts, not pixels
        pixels = order[ends[k - 1]:ends[k]]
        if len(pixels):
            p = points[:, pixels].astype(np.float64)
            out[:, pixels] = (D[k, :3, :3] - np.eye(3)) @ p + D[k, :3, 3:4]
    return flow


def visibility_mask(points_t: np.ndarray, part_ids_t: np.ndarray, flow: np.ndarray,
                    points_ts: np.ndarray, part_ids_ts: np.ndarray, K: Intrinsics,
                    window: int = 5, tolerance: float = 0.01,
                    footprints: float = 1.5) -> np.ndarray:
    """Which pixels of frame t are seen again at t+s (the data association).

    An arm pixel is visible when, within a ``window`` x ``window`` neighbourhood of where
    its moved point x_t + flow projects at t+s, some pixel of the same part holds a point
    within the tolerance of it (the distance in the link's frame equals the camera-frame
    distance, since the link moves rigidly). The tolerance is ``tolerance`` metres (the
    original's 1 cm at 240x320) or ``footprints`` pixel footprints (z / f) at the point's
    depth, whichever is larger: at 60x80 one pixel spans ~1.5 cm at 1 m, and a fixed 1 cm
    would call a fifth of the arm invisible. The background does not move: a background
    pixel is visible when the same pixel at t+s is background within the tolerance.
    Pixels without depth are never visible.
    """
    H, W = part_ids_t.shape
    has_point = points_t[2] > 0
    visible = np.zeros((H, W), dtype=bool)

    background = has_point & (part_ids_t == 0)
    tol = np.maximum(tolerance, footprints * points_t[2] / K.fx)
    same = ((points_ts - points_t) ** 2).sum(axis=0) < tol**2
    visible[background] = (same & (part_ids_ts == 0) & (points_ts[2] > 0))[background]

    rows, cols = np.nonzero(has_point & (part_ids_t > 0))
    moved = (points_t[:, rows, cols] + flow[:, rows, cols]).T  # (N, 3)
    col, row = project(moved.T, K)
    ok = np.isfinite(col) & np.isfinite(row)
    col = np.where(ok, np.rint(col), -10**6).astype(np.int64)
    row = np.where(ok, np.rint(row), -10**6).astype(np.int64)
    ids = part_ids_t[rows, cols]
    tol2 = tol[rows, cols] ** 2
    target_points = points_ts.reshape(3, -1).T  # (H W, 3): one gather per offset
    target_ids = part_ids_ts.ravel()
    seen = np.zeros(len(rows), dtype=bool)
    half = window // 2
    # Nearest offsets first; a pixel found is not searched again, so most of the work is
    # the first offset (the point lands where it projects).
    offsets = sorted(((dr, dc) for dr in range(-half, half + 1) for dc in range(-half, half + 1)),
                     key=lambda o: o[0] ** 2 + o[1] ** 2)
    todo = np.flatnonzero(ok)
    for dr, dc in offsets:
        if not len(todo):
            break
        r = row[todo] + dr
        c = col[todo] + dc
        inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
        idx = np.where(inside, r * W + c, 0)
        target = target_points[idx]
        close = ((target - moved[todo]) ** 2).sum(axis=1) < tol2[todo]
        found = inside & (target_ids[idx] == ids[todo]) & close & (target[:, 2] > 0)
        seen[todo[found]] = True
        todo = todo[~found]
    visible[rows, cols] = seen
    return visible
