"""``FramePairDataset``: pairs of frames (t, t+s) from recorded shards, with ground truth.

Each item is a dict of torch tensors:

=====================  ===============  ==================================================
key                    shape, dtype     value
=====================  ===============  ==================================================
``points``             (3,H,W) float32  XYZ of frame t in the camera frame (0 = no depth)
``next_points``        (3,H,W) float32  XYZ of frame t+s
``control``            (7,) float32     u = (q_{t+s} - q_t) / (s / fps), rad/s
``joint_angles``       (7,) float32     q_t (measured)
``next_joint_angles``  (7,) float32     q_{t+s}
``flow``               (3,H,W) float32  ground-truth 3D flow t -> t+s (m), 0 on background
``visible``            (H,W) bool       pixels of t seen again at t+s
``parts``              (H,W) int64      majority part ids at t (0 background, 1..7 s0..w2)
``poses``              (P,4,4) float32  link poses in the camera frame at t (P = 7, or 8
                                       with the object's pose last in an object scene)
``next_poses``         (P,4,4) float32  the same at t+s
=====================  ===============  ==================================================

Points are the model's area-resized images (``sepn_drake.sim.resize``). Flow is computed
at load time from frame t's stored part moments and the link poses
(``resize.flow_from_part_moments``: the block average of the sensor-resolution flow), and
visibility with ``sepn_drake.sim.ground_truth``, the station's own. Splits are by
trajectory: a trajectory's hash decides its split, so no trajectory is in two splits and
adding shards never moves a trajectory to another split.

With ``depth_noise`` (a ``config.NoiseConfig``), a share ``noise_fraction`` of the pairs
read the noisy copy the shards hold (``recording.noisy_copy``: noise drawn at the sensor's
resolution, then resized) and a camera jitter with ``depth_noise``'s sigmas (a
training-time data mix for the noisy condition). The same pairs are noisy on every load,
and the flow of a noisy point is still its link's exact motion, as in recorded noisy data.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path

import h5py
import numpy as np
import torch
import yaml
from torch.utils.data import Dataset

from ..config import ObjectConfig
from ..sim import object_scene, se3
from ..sim.camera import Intrinsics
from ..sim.ground_truth import visibility_mask
from ..sim.noise import jittered_camera_pose
from ..sim.resize import flow_from_sparse_moments, move_sparse_moments, sparse_part_moments
from . import frame_cache
from .shards import ShardError, check_consistent, list_shards, read_metadata

SPLITS = ("train", "val", "test")
DEFAULT_FRACTIONS = (0.7, 0.15, 0.15)
_ITEM_DATASETS = frame_cache.PAIR_ARRAYS


def camera_jitter(noise_config, rng: np.random.Generator) -> np.ndarray:
    """X_C'C, camera frame to a jittered camera's (the noisy station's per-trajectory
    camera-pose perturbation, ``noise.jittered_camera_pose``), for augmentation: moving the
    points rigidly stands in for re-rendering from the moved camera (off by a fraction of a
    pixel at the noisy sensor's 5 mm / 5 mrad)."""
    if noise_config.camera_position_sigma == 0 and noise_config.camera_rotation_sigma == 0:
        return np.eye(4)
    return se3.inverse(jittered_camera_pose(np.eye(4), noise_config, rng))


def move_points(X: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(3, H, W) points moved by the 4x4 transform X; pixels without depth stay zero."""
    return np.where(points[2] > 0, se3.transform_points(X, points), 0.0).astype(np.float32)


def trajectory_split(key: str, fractions=DEFAULT_FRACTIONS, seed: int = 0) -> str:
    """The split of the trajectory named ``key`` (e.g. "shard-00003/trajectory_0001")."""
    digest = hashlib.sha256(f"{seed}:{key}".encode()).digest()
    u = int.from_bytes(digest[:8], "big") / 2**64
    edges = np.cumsum(fractions) / np.sum(fractions)
    return SPLITS[int(np.searchsorted(edges, u, side="right"))]


def _readable_metadata(root: Path, skip_bad: bool) -> dict[Path, dict]:
    """{shard: metadata} of the shards in ``root`` that belong together; bad shards are
    errors, or left out with a warning when ``skip_bad``."""
    paths = list_shards(root)
    if not paths:
        raise ShardError(f"No shards (shard-*.h5) in {root}; collect data with "
                         f"scripts/collect_data.py --out {root}.")
    metas = {}
    for path in paths:
        try:
            metas[path] = read_metadata(path)
        except ShardError as e:
            if not skip_bad:
                raise
            warnings.warn(f"Skipping bad shard: {e}", stacklevel=3)
    if not metas:
        raise ShardError(f"Every shard in {root} is bad; recollect the data.")
    check_consistent(metas)
    return metas


def collate(items: list[dict]) -> dict:
    """Items of a ``FramePairDataset`` stacked into one batch, as a DataLoader makes it."""
    return {k: torch.stack([item[k] for item in items]) for k in items[0]}


def batches(dataset, indices, batch_size: int = 16):
    """The items at ``indices``, in order, as batches of ``batch_size``."""
    for i in range(0, len(indices), batch_size):
        yield collate([dataset[int(j)] for j in indices[i:i + batch_size]])


def _check_split_and_step(split: str | None, step: int) -> None:
    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS} or None, got {split!r}.")
    if step < 1:
        raise ValueError(f"step must be >= 1 frame, got {step}.")


def _object_turns(first: dict) -> int:
    """An object scene's box: the turns its pose labels are taken among (its symmetric
    equivalents); 0 without an object."""
    scene = yaml.safe_load(first["config_yaml"]).get("object")
    return 0 if scene is None else object_scene.symmetric_turns(
        ObjectConfig(size=list(scene.get("size", ObjectConfig().size))))


class FramePairDataset(Dataset):
    """Frame pairs (t, t+step) of the shards in ``root`` (a directory or one shard file).

    ``split`` is "train", "val", "test" or None (all). A shard that cannot be read is an
    error naming it, unless ``skip_bad`` (then it is left out with a warning). Shards of
    different resolution or camera are an error.
    """

    def __init__(self, root: str | Path, split: str | None = "train", step: int = 2,
                 fractions=DEFAULT_FRACTIONS, split_seed: int = 0, skip_bad: bool = False,
                 depth_noise=None, noise_fraction: float = 1.0, noise_seed: int = 0,
                 cache: bool = False):
        _check_split_and_step(split, step)
        self.root = Path(root)
        self.split = split
        self.step = step
        # Depth-noise augmentation (a NoiseConfig): pair i is noisy when a generator seeded
        # with (noise_seed, i) says so, with the same noise every time it is loaded, so
        # resumed runs see the same data.
        self.depth_noise, self.noise_fraction, self.noise_seed = \
            depth_noise, noise_fraction, noise_seed
        metas = _readable_metadata(self.root, skip_bad)
        first = next(iter(metas.values()))
        self._read_camera(first)
        if depth_noise is not None and noise_fraction > 0:
            self._check_noisy_copies(metas)
        self.dt = step / self._fps
        self.metadata = self._describe(metas, first, fractions)
        self._paths = list(metas)
        self._object_turns = _object_turns(first)
        # The frame cache (frame_cache.py): the same values, read without inflating them.
        self.cache = cache
        if cache:
            self._check_frame_caches()
        self._index_pairs(metas, fractions, split_seed)
        self._files = {}
        self._groups = {}  # trajectory number -> its open datasets
        self._pid = os.getpid()

    def _read_camera(self, first: dict) -> None:
        """The model's and the sensor's intrinsics and the frame rate the shards hold."""
        self.intrinsics = Intrinsics(**json.loads(first["intrinsics"]))
        self.resolution = (self.intrinsics.height, self.intrinsics.width)
        self._fps = float(first["fps"])
        self.sensor_intrinsics = Intrinsics(**json.loads(first["sensor_intrinsics"]))

    def _check_noisy_copies(self, metas: dict[Path, dict]) -> None:
        if not all(m.get("noisy_copy", False) for m in metas.values()):
            raise ShardError(
                f"Noise augmentation (depth_noise_fraction {self.noise_fraction}) reads the "
                f"noisy copy that shards recorded with recording.noisy_copy: true hold, and "
                f"the shards in {self.root} have none. Recollect them with that setting (as "
                "diagrams/sim.yaml has it), or set depth_noise_fraction: 0.")

    def _describe(self, metas: dict[Path, dict], first: dict, fractions) -> dict:
        """``metadata``: what the shards were recorded with and what this dataset takes of
        them (its trajectory and pair counts are added once the pairs are indexed)."""
        return {
            "shards": [str(p) for p in metas],
            "fps": self._fps,
            "step": self.step,
            "dt": self.dt,
            "sensor_resolution": (self.sensor_intrinsics.height, self.sensor_intrinsics.width),
            "camera_pose": np.asarray(first["camera_pose"], float),
            "part_names": json.loads(first["part_names"]),
            "joint_names": json.loads(first["joint_names"]),
            "noise_enabled": bool(first["noise_enabled"]),
            "config_yaml": first["config_yaml"],
            "package_version": first["package_version"],
            "seeds": sorted({int(m["seed"]) for m in metas.values()}),
            "split": self.split,
            "fractions": tuple(fractions),
        }

    def _check_frame_caches(self) -> None:
        stale = [p for p in self._paths if not frame_cache.is_current(p)]
        if stale:
            raise ShardError(
                f"{len(stale)} of the {len(self._paths)} shards in {self.root} have no "
                f"current frame cache (first: {stale[0].name}): build it with python -m "
                f"sepn_drake.data.frame_cache {self.root}, or train without data_cache.")

    def _index_pairs(self, metas: dict[Path, dict], fractions, split_seed: int) -> None:
        """The split's trajectories and the index of each one's first pair; a split without
        pairs is an error."""
        split, step = self.split, self.step
        self._trajectories = []  # (shard number, group name, frames)
        for s, (path, meta) in enumerate(metas.items()):
            for name, frames in meta["trajectories"].items():
                # An object scene's trajectory ends, as data, where the box leaves the table.
                frames = min(frames, meta.get("object_frames", {}).get(name, frames))
                key = f"{path.stem}/{name}"
                if split is None or trajectory_split(key, fractions, split_seed) == split:
                    self._trajectories.append((s, name, frames))
        self.trajectory_keys = [f"{self._paths[s].stem}/{n}" for s, n, _ in self._trajectories]
        counts = np.array([max(0, f - step) for _, _, f in self._trajectories], np.int64)
        self._offsets = np.concatenate([[0], np.cumsum(counts)])
        if len(self._offsets) == 1 or self._offsets[-1] == 0:
            total = sum(len(m["trajectories"]) for m in metas.values())
            raise ShardError(
                f"Split {split!r} of {self.root} holds no frame pairs ({len(self._trajectories)} "
                f"of its {total} trajectories fall in it, step {step}): collect more "
                "trajectories (the split is by trajectory), or choose other fractions.")
        self.metadata["trajectories"] = len(self._trajectories)
        self.metadata["pairs"] = int(self._offsets[-1])

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def __getstate__(self):  # open HDF5 handles stay in their process (DataLoader workers)
        state = dict(self.__dict__)
        state["_files"] = {}
        state["_groups"] = {}
        return state

    def _file(self, s: int):  # after __getitem__'s fork check: handles of this process
        f = self._files.get(s)
        if f is None:
            try:
                f = h5py.File(self._paths[s], "r")
            except OSError as e:
                raise ShardError(f"Shard {self._paths[s]} cannot be opened ({e}); run "
                                 "scripts/collect_data.py --verify on its directory.") from e
            self._files[s] = f
        return f

    def locate(self, index: int) -> tuple[str, int]:
        """(trajectory key, frame t) of item ``index``."""
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} pairs.")
        j = int(np.searchsorted(self._offsets, index, side="right")) - 1
        return self.trajectory_keys[j], int(index - self._offsets[j])

    def __getitem__(self, index: int) -> dict:
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} pairs.")
        j = int(np.searchsorted(self._offsets, index, side="right")) - 1
        s, name, _ = self._trajectories[j]
        t = int(index - self._offsets[j])
        u = t + self.step
        noisy, jitter = False, None
        if self.depth_noise is not None:
            rng = np.random.default_rng([self.noise_seed, index])
            if rng.random() < self.noise_fraction:
                noisy, jitter = True, camera_jitter(self.depth_noise, rng)
        prefix = "noisy_" if noisy else ""
        try:
            if self._pid != os.getpid():  # forked (a DataLoader worker): open anew
                self._files, self._groups, self._pid = {}, {}, os.getpid()
            group = self._groups.get(j)
            if group is None and self.cache:
                group = self._groups[j] = frame_cache.open_trajectory(self._paths[s], name)
            elif group is None:
                g = self._file(s)[name]
                group = self._groups[j] = {k: g[k] for k in g if k in _ITEM_DATASETS}
            frames = slice(t, u + 1, self.step)  # frames t and t+s: a fast hyperslab read
            # np.array: a cached memory map becomes this item's own array.
            points = np.array(group[prefix + "points"][frames])
            parts = np.array(group[prefix + "parts"][frames])
            moments = group[prefix + "part_moments"]
            if isinstance(moments, frame_cache.SparseMoments):
                index, value = moments.frame(t)
            else:
                index, value, _ = sparse_part_moments(moments[t][None])
            q = np.array(group["position"][frames])
            poses = np.array(group["link_poses"][frames])
            if "object_pose" in group:  # an object scene: the object is the last part
                poses = np.concatenate([poses, np.array(group["object_pose"][frames])[:, None]],
                                       axis=1)
        except OSError as e:
            raise ShardError(f"Reading {self._paths[s]} {name} frames {t},{u} failed ({e}): "
                             "the shard is corrupt. Run scripts/collect_data.py --verify, "
                             "delete the bad shard and rerun the collection.") from e
        if jitter is not None:
            points = [move_points(jitter, p) for p in points]
            value = move_sparse_moments(jitter, value)
            poses = jitter @ poses  # the links as the moved camera sees them
        flow = flow_from_sparse_moments(index, value, self.resolution, poses[0], poses[1])
        visible = visibility_mask(points[0], parts[0], flow, points[1], parts[1],
                                  self.intrinsics)
        if self._object_turns:  # the box's pose label as its image tells it (after the flow)
            poses = poses.copy()
            for k in range(2):
                poses[k, -1] = object_scene.canonical_pose(poses[k, -1], self._object_turns)
        return {
            "points": torch.from_numpy(points[0]),
            "next_points": torch.from_numpy(points[1]),
            "control": torch.from_numpy(((q[1] - q[0]) / self.dt).astype(np.float32)),
            "joint_angles": torch.from_numpy(q[0].astype(np.float32)),
            "next_joint_angles": torch.from_numpy(q[1].astype(np.float32)),
            "flow": torch.from_numpy(np.ascontiguousarray(flow, np.float32)),
            "visible": torch.from_numpy(visible),
            "parts": torch.from_numpy(parts[0].astype(np.int64)),
            "poses": torch.from_numpy(poses[0].astype(np.float32)),
            "next_poses": torch.from_numpy(poses[1].astype(np.float32)),
        }
