"""Shard I/O: the HDF5 shard format (``docs/data-format.md``), writing a shard in one go,
reading its metadata, and checking shards and their agreement within one dataset.

A collection is cut into shards of ``trajectories_per_shard`` trajectories of
``trajectory_frames`` frames. A shard is assembled in memory and written under a temporary
name, then renamed (``recorder.Recorder.record_shard``): a shard under its final name is
always whole.
"""

import functools
import json
import os
from pathlib import Path

import h5py
import numpy as np
import yaml

from .. import __version__
from ..config import NUM_JOINTS, RIGHT_ARM_JOINTS, StationConfig, dump_yaml
from ..sim.ground_truth import part_names

FORMAT_VERSION = 2  # 2: model-resolution points and part moments from a sensor-resolution render
SHARD_GLOB = "shard-*.h5"
FRAME_DATASETS = ("points", "parts", "part_share", "part_moments", "position", "velocity",
                  "position_commanded", "command", "command_applied", "link_poses", "time")
# An object scene's shards also hold the object's pose in the camera and whether it moves.
OBJECT_DATASETS = ("object_pose", "object_moved")


class ShardError(RuntimeError):
    """A shard is missing, truncated, corrupt or inconsistent; the message names it."""


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.h5"


def frames_per_shard(config: StationConfig) -> int:
    return config.recording.trajectory_frames * config.recording.trajectories_per_shard


def num_shards(config: StationConfig, frames: int) -> int:
    """Shards needed for at least ``frames`` frames (every shard is whole)."""
    if frames <= 0:
        raise ValueError(f"--frames must be positive, got {frames}.")
    return -(-frames // frames_per_shard(config))


def shard_metadata(config: StationConfig, intrinsics, X_WC: np.ndarray,
                   index: int | None = None, sensor_intrinsics=None) -> dict:
    """Root attributes of a shard recorded with ``config`` by a camera at ``X_WC`` that
    renders at ``sensor_intrinsics`` (default: ``intrinsics``) and resizes to ``intrinsics``
    (the model's images)."""
    c = config
    meta = {
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        "config_yaml": dump_yaml(c),
        "seed": int(c.recording.seed),
        "intrinsics": json.dumps(intrinsics.as_dict()),
        "resolution": np.array([intrinsics.height, intrinsics.width]),
        "sensor_intrinsics": json.dumps((sensor_intrinsics or intrinsics).as_dict()),
        "noisy_copy": bool(c.recording.noisy_copy),
        "camera_pose": X_WC,
        "fps": float(c.camera.fps),
        "part_names": json.dumps(list(part_names(c.object is not None))),
        "joint_names": json.dumps(list(RIGHT_ARM_JOINTS)),
        "noise_enabled": bool(c.noise.enabled),
        "trajectory_frames": int(c.recording.trajectory_frames),
        "num_trajectories": int(c.recording.trajectories_per_shard),
    }
    if index is not None:
        meta["shard_index"] = int(index)
    return meta


class ShardWriter:
    """Builds one shard in memory (root attributes, one group per trajectory, then
    ``complete``) and writes it to ``path`` in one go when the ``with`` block ends.

    HDF5 does not recover from a failed write (a full disk can crash the library), so the
    file is assembled with h5py's in-memory driver and written with plain file I/O, whose
    errors are ordinary ``OSError`` s; the file is fsynced before the caller renames it.
    """

    def __init__(self, path: Path, metadata: dict, compression_level: int = 4):
        self.path = Path(path)
        self._level = compression_level
        self._file = h5py.File(self.path.name, "w", driver="core", backing_store=False,
                               track_order=True)
        for key, value in metadata.items():
            self._file.attrs[key] = value
        self._file.attrs["complete"] = False

    def add_trajectory(self, j: int, trajectory: dict) -> None:
        group = self._file.create_group(f"trajectory_{j:04d}")
        for name, array in trajectory["data"].items():
            opts = {"fletcher32": True, "track_times": False}
            if array.ndim >= 3:  # images: one chunk per frame, compressed
                opts.update(chunks=(1, *array.shape[1:]), compression="gzip",
                            compression_opts=self._level, shuffle=True)
            else:
                opts.update(chunks=True)
            group.create_dataset(name, data=array, **opts)
        for key, value in trajectory["attrs"].items():
            group.attrs[key] = value

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self._file.attrs["complete"] = True
                self._file.flush()
                image = self._file.id.get_file_image()
        finally:
            self._file.close()
        if exc_type is None:
            with open(self.path, "wb") as fh:
                fh.write(image)
                fh.flush()
                os.fsync(fh.fileno())
        return False


def list_shards(root: str | Path) -> list[Path]:
    root = Path(root)
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise ShardError(f"Data directory {root} does not exist; collect data with "
                         f"scripts/collect_data.py --out {root}.")
    return sorted(root.glob(SHARD_GLOB))


def read_metadata(path: str | Path) -> dict:
    """Root attributes and trajectory lengths of a shard; ShardError if it is unreadable."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            meta = {key: _attr(value) for key, value in f.attrs.items()}
            trajectories, on_table, top = {}, {}, None
            for name in f:
                if name.startswith("trajectory_"):
                    group = f[name]
                    wanted = FRAME_DATASETS + (OBJECT_DATASETS if "object" in json.loads(
                        meta.get("part_names", "[]")) else ())
                    missing = [d for d in wanted if d not in group]
                    if missing:
                        raise ShardError(f"Shard {path} is corrupt: {name} lacks {missing}. "
                                         "Delete it and rerun the collection to redo it.")
                    trajectories[name] = int(group["time"].shape[0])
                    if "object_pose" in group:
                        if top is None:  # the table's height, read once a shard
                            top = yaml.safe_load(meta["config_yaml"])["object"]["table"][
                                "top_z"]
                        on_table[name] = _frames_on_table(group, top)
    except ShardError:
        raise
    except (OSError, KeyError, ValueError) as e:
        raise ShardError(f"Shard {path} cannot be read ({e}): it is truncated or corrupt. "
                         "Delete it and rerun the collection to redo it, or pass skip_bad "
                         "(--skip-bad) to leave it out.") from e
    if meta.get("format_version") != FORMAT_VERSION:
        raise ShardError(f"Shard {path} has format version {meta.get('format_version')}, this "
                         f"package reads version {FORMAT_VERSION}. Recollect it.")
    if not meta.get("complete", False):
        raise ShardError(f"Shard {path} is incomplete (its 'complete' flag is not set). "
                         "Delete it and rerun the collection to redo it.")
    if len(trajectories) != meta["num_trajectories"]:
        raise ShardError(f"Shard {path} holds {len(trajectories)} trajectories, its metadata "
                         f"says {meta['num_trajectories']}: it is corrupt. Delete it and rerun.")
    meta["trajectories"] = trajectories
    if on_table:
        meta["object_frames"] = on_table
    return meta


# A box lower than this below the table top has left it (pushed off, it falls).
OFF_TABLE = 0.02


def _frames_on_table(group, top: float) -> int:
    """The leading frames of an object-scene trajectory in which the box is on the table
    (its top at ``top``, world z): frame pairs past them (the box pushed off, falling) are
    not training data."""
    X_WC = np.asarray(group.attrs["camera_pose"], float)
    z = np.einsum("j,tjk->tk", X_WC[2], group["object_pose"][()])[:, 3]
    off = np.flatnonzero(z < top - OFF_TABLE)
    return int(off[0]) if len(off) else len(z)


def _attr(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def camera_signature(meta: dict) -> tuple:
    """What must agree between shards of one dataset: resolution, intrinsics, camera."""
    return (tuple(int(x) for x in meta["resolution"]), meta["intrinsics"],
            tuple(np.round(np.asarray(meta["camera_pose"], float).ravel(), 6)),
            meta["sensor_intrinsics"], float(meta["fps"]))


# The config sections that say what a recorded frame means: the scene, the sensor (and its
# noise) and how the arm answers a command. The rest (seeds, lengths, the sampling and
# motion distributions, compression) may differ between the shards of one dataset.
MEANING_SECTIONS = ("model", "arm", "camera", "room", "noise")
NOT_MEANING = ("model.cache_dir", "arm.initial_positions")


@functools.lru_cache(maxsize=64)
def data_meaning(config_yaml: str) -> dict:
    """{dotted key: value} of the settings in a shard's ``config_yaml`` that change what
    its data means; a clean sensor's noise parameters are left out (they are unused)."""
    config = yaml.safe_load(config_yaml)
    flat = {}

    def walk(node, key):
        if isinstance(node, dict):
            for name, value in node.items():
                walk(value, f"{key}.{name}")
        elif key not in NOT_MEANING:
            flat[key] = node

    for section in MEANING_SECTIONS:
        walk(config.get(section, {}), section)
    if not flat.get("noise.enabled", False):
        flat = {k: v for k, v in flat.items() if k == "noise.enabled"
                or not k.startswith("noise.")}
    return flat


def check_consistent(metas: dict[Path, dict]) -> None:
    """ShardError naming two shards whose resolution, camera or rate differ, or any other
    setting that changes what the data means (``data_meaning``: noise, scene, arm)."""
    items = list(metas.items())
    if not items:
        return
    first_path, first = items[0]
    ref = camera_signature(first)
    for path, meta in items[1:]:
        sig = camera_signature(meta)
        if sig != ref:
            what = ["resolution", "intrinsics", "camera pose", "sensor", "fps"]
            diff = [w for w, a, b in zip(what, ref, sig) if a != b]
            raise ShardError(
                f"Shards {first_path} and {path} differ in {', '.join(diff)} "
                f"(resolution {ref[0]} vs {sig[0]}): one dataset must come from one camera. "
                "Put them in separate data directories.")
    ref = data_meaning(first["config_yaml"])
    for path, meta in items[1:]:
        if meta["config_yaml"] == first["config_yaml"]:
            continue
        other = data_meaning(meta["config_yaml"])
        # Keys only one of them has are settings added to the package in between.
        diff = [k for k in ref if k in other and ref[k] != other[k]]
        if diff:
            raise ShardError(
                f"Shards {first_path} and {path} were recorded with different settings: "
                + "; ".join(f"{k} {ref[k]!r} vs {other[k]!r}" for k in diff[:4])
                + (f" and {len(diff) - 4} more" if len(diff) > 4 else "")
                + ". Their data means different things: put them in separate data "
                "directories.")


def verify_shard(path: str | Path) -> str | None:
    """Reads every byte of a shard (checksums included); None if good, else the problem."""
    try:
        meta = read_metadata(path)
        H, W = (int(x) for x in meta["resolution"])
        P = len(json.loads(meta["part_names"]))
        has_object = "object" in json.loads(meta["part_names"])
        with h5py.File(path, "r") as f:
            for name, T in meta["trajectories"].items():
                group = f[name]
                shapes = {"points": (T, 3, H, W), "parts": (T, H, W), "part_share": (T, H, W),
                          "part_moments": (T, P, 4, H, W),
                          "link_poses": (T, NUM_JOINTS, 4, 4), "time": (T,),
                          "object_pose": (T, 4, 4), "object_moved": (T,)}
                noisy = ("noisy_points", "noisy_parts", "noisy_part_moments")
                for name_, base in zip(noisy, ("points", "parts", "part_moments")):
                    shapes[name_] = shapes[base]
                for d in FRAME_DATASETS + (noisy if meta.get("noisy_copy") else ()) + (
                        OBJECT_DATASETS if has_object else ()):
                    data = group[d][()]  # decompresses and checks fletcher32
                    want = shapes.get(d, (T, NUM_JOINTS))
                    if data.shape != want:
                        return f"{name}/{d} has shape {data.shape}, expected {want}"
                    if data.dtype.kind == "f" and not np.all(np.isfinite(data)):
                        return f"{name}/{d} holds non-finite values"
                    if d == "part_moments":
                        share = data[:, :, 0].sum(axis=1)  # arm share of each block
                        if share.min(initial=0) < -1e-4 or share.max(initial=0) > 1 + 1e-4:
                            return f"{name}/part_moments has part shares outside [0, 1]"
                    if d == "parts" and data.max(initial=0) > P:
                        return f"{name}/parts holds part ids above {P}"
                    if d == "parts" and not data.any(axis=(1, 2)).all():
                        empty = np.flatnonzero(~data.any(axis=(1, 2)))
                        return (f"{name}: {len(empty)} of {T} frames hold no arm pixel (first: "
                                f"frame {empty[0]}): the camera does not see the arm. Check "
                                "camera.position and camera.target in its config_yaml")
    except ShardError as e:
        return str(e)
    except (OSError, KeyError, ValueError) as e:
        return f"unreadable data ({e})"
    return None


def verify(root: str | Path) -> dict[Path, str]:
    """{bad shard: problem} over every shard in ``root`` (empty when all are good)."""
    bad = {}
    metas = {}
    for path in list_shards(root):
        problem = verify_shard(path)
        if problem:
            bad[path] = problem
        else:
            metas[path] = read_metadata(path)
    try:
        check_consistent(metas)
    except ShardError as e:
        bad[Path(root)] = str(e)
    return bad
