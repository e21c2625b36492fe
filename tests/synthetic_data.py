"""A tiny in-memory stand-in for ``FramePairDataset``: rigid blocks moving in front of a wall.

Same keys, shapes and attributes as the real dataset, so the trainer's tests need no
collected data. Part k (1..3) is a block at depth ~1.5 m; the control drives its motion: a
rotation of 0.1 u_k rad about the camera's z axis through the block's centre plus a
translation 0.01 u_{k+3} m along x; its image position shifts with the joint angle q_k.
Background (a wall at 2 m) is static; a corner has no depth.
"""

import copy
from pathlib import Path

import torch

from sepn_drake.sim.camera import Intrinsics
from sepn_drake.sim.se3_torch import pose_to_matrix, to_homogeneous

BLOCKS = ((slice(3, 13), slice(3, 13)), (slice(15, 28), slice(5, 18)),
          (slice(6, 24), slice(20, 29)))


class SyntheticPairs(torch.utils.data.Dataset):
    def __init__(self, n: int = 64, height: int = 32, width: int = 32, seed: int = 0,
                 crash_after: int | None = None, nan_after: int | None = None):
        self.intrinsics = Intrinsics(width=width, height=height, fx=30.0, fy=30.0,
                                     cx=width / 2 - 0.5, cy=height / 2 - 0.5)
        self.resolution = (height, width)
        # frames 2 apart at 30 Hz, as recorded data (the servo reads its prediction horizon)
        self.metadata = {"version": "synthetic-1", "seed": seed, "pairs": n, "fps": 30.0,
                         "step": 2, "dt": 2 / 30}
        self.crash_after, self.nan_after, self.calls = crash_after, nan_after, 0
        g = torch.Generator().manual_seed(seed)
        self.items = [self._make(g) for _ in range(n)]

    def _make(self, g) -> dict:
        H, W = self.resolution
        K = self.intrinsics
        control = torch.rand(7, generator=g) * 2 - 1
        joint_angles = torch.rand(7, generator=g) * 2 - 1
        depth = torch.full((H, W), 2.0)
        parts = torch.zeros(H, W, dtype=torch.int64)
        for k, (rows, cols) in enumerate(BLOCKS, start=1):
            shift = int(round(2 * joint_angles[k - 1].item()))  # the scene varies with q
            cols = slice(cols.start + shift, cols.stop + shift)
            depth[rows, cols] = 1.5 + 0.05 * k
            parts[rows, cols] = k
        depth[:3, -3:] = 0.0  # no depth here
        rows, cols = torch.meshgrid(torch.arange(H, dtype=torch.float32),
                                    torch.arange(W, dtype=torch.float32), indexing="ij")
        points = torch.stack([(cols - K.cx) / K.fx * depth, (rows - K.cy) / K.fy * depth, depth])
        poses = torch.eye(4).repeat(7, 1, 1)
        next_poses = poses.clone()
        flow = torch.zeros(3, H, W)
        for k in range(1, len(BLOCKS) + 1):
            sel = parts == k
            centre = points[:, sel].mean(1)
            delta = torch.zeros(6)
            delta[5] = 0.1 * control[k - 1]
            delta[0] = 0.01 * control[k + 2]
            D = to_homogeneous(pose_to_matrix(delta))
            # Rotation about the block's centre: D' = T(c) D T(-c).
            C = torch.eye(4)
            C[:3, 3] = centre
            D = C @ D @ torch.linalg.inv(C)
            p = points[:, sel]
            flow[:, sel] = D[:3, :3] @ p + D[:3, 3:] - p
            poses[k - 1, :3, 3] = centre
            next_poses[k - 1] = D @ poses[k - 1]
        return {"points": points, "next_points": points + flow, "control": control,
                "joint_angles": joint_angles, "next_joint_angles": joint_angles + 0.01 * control,
                "flow": flow, "visible": depth > 0, "parts": parts, "poses": poses,
                "next_poses": next_poses}

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict:
        self.calls += 1
        if self.crash_after is not None and self.calls > self.crash_after:
            raise RuntimeError("simulated crash")
        item = self.items[index]
        if self.nan_after is not None and self.calls > self.nan_after:
            item = {**item, "points": torch.full_like(item["points"], float("nan"))}
        return item


def write_shard(out_dir, index: int, config, trajectories: int = 2, frames: int = 6,
                arm: bool = True):
    """Shard ``index`` as the recorder writes it (``shards.ShardWriter``, a real HDF5
    file) with ``config``'s metadata, but without Drake: a wall 2 m away and, with ``arm``,
    the blocks of ``SyntheticPairs`` as links 1-3, moving sideways a pixel a frame."""
    import copy
    import json

    import numpy as np

    from sepn_drake.data.shards import ShardWriter, shard_metadata, shard_name
    from sepn_drake.sim.camera import CameraGeometry, look_at
    from sepn_drake.sim.resize import area_resize

    config = copy.deepcopy(config)
    c = config.camera
    K = CameraGeometry.from_config(c).model
    X_WC = look_at(c.position, c.target, c.up)
    config.recording.trajectories_per_shard = trajectories
    config.recording.trajectory_frames = frames
    config.recording.noisy_copy = False  # no noisy copy is written
    path = Path(out_dir) / shard_name(index)
    with ShardWriter(path, shard_metadata(config, K, X_WC, index)) as writer:
        for j in range(trajectories):
            depth = np.full((frames, c.height, c.width), 2.0, np.float32)
            parts = np.zeros((frames, c.height, c.width), np.uint8)
            poses = np.tile(np.eye(4), (frames, 7, 1, 1))
            for t in range(frames):
                for k, (rows, cols) in enumerate(BLOCKS if arm else (), start=1):
                    cols = slice(cols.start + t, cols.stop + t)
                    depth[t, rows, cols] = 1.5 + 0.05 * k
                    parts[t, rows, cols] = k
                    poses[t, k - 1, 0, 3] = t * (1.5 + 0.05 * k) / K.fx  # a pixel a frame
            q = np.linspace(0, 0.1 * (j + 1), frames)[:, None] * np.ones(7)
            images = [area_resize(d, p, K, 1) for d, p in zip(depth, parts)]
            data = {name: np.stack([im[name] for im in images])
                    for name in ("points", "parts", "part_share", "part_moments")}
            data.update({"position": q, "velocity": np.zeros_like(q),
                    "position_commanded": q, "command": np.zeros_like(q),
                    "command_applied": np.zeros_like(q), "link_poses": poses,
                    "time": np.arange(frames) / c.fps})
            writer.add_trajectory(j, {"data": data, "attrs": {
                "camera_pose": X_WC, "start_positions": q[0], "motions": json.dumps([])}})
    return path


def tiny_config(base, frames=12, trajectories=2, seed=5, sensor=False):
    """A small collection. Without ``sensor`` it renders one ray a model pixel and stores
    no noisy copy: the collection's mechanics (resume, locks, faults) do not depend on
    the sensor, and it is 3x quicker."""
    config = copy.deepcopy(base)
    config.recording.trajectory_frames = frames
    config.recording.trajectories_per_shard = trajectories
    config.recording.seed = seed
    if not sensor:
        config.camera.sensor_width = config.camera.sensor_height = 0
        config.recording.noisy_copy = False
    return config
