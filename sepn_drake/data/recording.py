"""Recording trajectories from the station into HDF5 shards, and checking shards.

A collection of N frames is cut into shards of ``trajectories_per_shard`` trajectories of
``trajectory_frames`` frames (rounded up to whole shards). Shard i is seeded by
``(recording.seed, i)`` only, so the same command gives identical data whatever the
number of workers, processes or machines that record it. The format is documented in
``docs/data-format.md``.

Each shard is assembled in memory, written to ``shard-XXXXX.h5.partial-<pid>`` in the
output directory and renamed to ``shard-XXXXX.h5`` only once complete and flushed to disk:
a shard under its final name is always whole. An interrupted run (Ctrl-C, ``kill -9``, a
full disk) loses the shards in progress and leaves at most a partial file (a ``kill -9``
during the final write), which the next run of the same command deletes and redoes.
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import functools
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import StationConfig, dump_yaml
from ..files import fsync_dir

FORMAT_VERSION = 1
SHARD_GLOB = "shard-*.h5"
MANIFEST = "collection.yaml"
FRAME_DATASETS = ("depth", "parts", "position", "velocity", "position_commanded", "command",
                  "command_applied", "link_poses", "time")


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


def shard_seed(config: StationConfig, index: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(config.recording.seed), int(index)])


def parse_shard_spec(spec: str | None, env=None) -> tuple[int, int]:
    """``"i/n"`` -> (i, n); None falls back to torchrun's RANK / WORLD_SIZE, else (0, 1)."""
    env = os.environ if env is None else env
    if spec is None:
        if "RANK" in env and "WORLD_SIZE" in env:
            spec = f"{env['RANK']}/{env['WORLD_SIZE']}"
        else:
            return 0, 1
    try:
        i, n = (int(x) for x in spec.split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like i/n (e.g. 0/4), got {spec!r}.") from None
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"--shard {spec}: need 0 <= i < n.")
    return i, n


# Recording ---------------------------------------------------------------------------------

class Recorder:
    """One station and simulator; records trajectories and writes shards."""

    def __init__(self, config: StationConfig):
        from pydrake.math import RigidTransform
        from pydrake.systems.analysis import Simulator

        from ..sim.camera import scaled_intrinsics
        from ..sim.station import make_station
        from .motions import MotionGenerator

        config.validate()
        self.config = config
        self.station = make_station(config)
        self.simulator = Simulator(self.station)
        self.context = self.simulator.get_mutable_context()
        self.plant = self.station.GetSubsystemByName("plant")
        self.camera = self.station.GetSubsystemByName("camera")
        self.camera_context = self.camera.GetMyMutableContextFromRoot(self.context)
        self.X_WC = np.asarray(self.camera.GetX_PB(self.camera_context).GetAsMatrix4())
        self._RigidTransform = RigidTransform
        self.intrinsics = scaled_intrinsics(config.camera)
        self.dt = 1.0 / config.camera.fps
        self.motions = MotionGenerator(config, self.plant, self.plant.GetVelocityUpperLimits(),
                                       self.X_WC, self.intrinsics)
        port = self.station.GetOutputPort
        self._ports = {name: port(name) for name in (
            "baxter.position_measured", "baxter.velocity_measured", "baxter.position_commanded",
            "baxter.link_poses_in_camera", "camera.depth_image", "camera.part_image")}
        self._command = self.station.GetInputPort("baxter.velocity_command")

    def _eval(self, name):
        return self._ports[name].Eval(self.context)

    def record_trajectory(self, seed: np.random.SeedSequence, frames: int,
                          progress: Callable[[int], None] | None = None) -> dict:
        """Records ``frames`` frames from a random reset pose; returns arrays and attrs."""
        from ..sim.noise import CommandChannel, jittered_camera_pose, noisy_depth
        from ..sim.station import set_arm_positions
        from .motions import frame_commands

        motion_seed, noise_seed = seed.spawn(2)
        rng = np.random.default_rng(motion_seed)
        noise_rng = np.random.default_rng(noise_seed)
        noise = self.config.noise
        scale = self.config.recording.depth_scale
        H, W = self.intrinsics.height, self.intrinsics.width

        X_WC = self.X_WC
        if noise.enabled:
            X_WC = jittered_camera_pose(self.X_WC, noise, noise_rng)
        self.camera.SetX_PB(self.camera_context, self._RigidTransform(X_WC))
        q0 = self.motions.sample_start(rng)
        self.context.SetTime(0.0)
        set_arm_positions(self.station, self.context, q0)
        channel = CommandChannel(noise, len(q0), noise_rng)
        self._command.FixValue(self.context, np.zeros(len(q0)))
        self.simulator.Initialize()

        out = {
            "depth": np.zeros((frames, H, W), np.uint16),
            "parts": np.zeros((frames, H, W), np.uint8),
            "link_poses": np.zeros((frames, 7, 4, 4)),
            "time": np.zeros(frames),
        }
        for name in ("position", "velocity", "position_commanded", "command",
                     "command_applied"):
            out[name] = np.zeros((frames, 7))
        motions = []
        commands = np.zeros((0, 7))
        max_depth = np.iinfo(np.uint16).max * scale
        for k in range(frames):
            if k > 0:
                self.simulator.AdvanceTo(k * self.dt)
            out["time"][k] = self.context.get_time()
            out["position"][k] = self._eval("baxter.position_measured")
            out["velocity"][k] = self._eval("baxter.velocity_measured")
            q_cmd = self._eval("baxter.position_commanded").copy()
            out["position_commanded"][k] = q_cmd
            out["link_poses"][k] = self._eval("baxter.link_poses_in_camera")
            depth = np.array(self._eval("camera.depth_image").data[:, :, 0], np.float32)
            if noise.enabled:
                depth = noisy_depth(depth, noise, noise_rng)
            ok = np.isfinite(depth) & (depth > 0) & (depth < max_depth)
            out["depth"][k] = np.where(ok, np.rint(depth / scale), 0).astype(np.uint16)
            out["parts"][k] = self._eval("camera.part_image")

            if len(commands) == 0:
                motion = self.motions.next_motion(q_cmd, rng)
                commands = frame_commands(motion, self.dt)
                motions.append({"kind": motion.kind, "start_frame": k,
                                "frames": len(commands),
                                "joints": [int(j) for j in motion.joints]})
            u, commands = commands[0], commands[1:]
            applied = channel.send(u)
            out["command"][k] = u
            out["command_applied"][k] = applied
            self._command.FixValue(self.context, applied)
            if progress is not None:
                progress(1)
        attrs = {"camera_pose": X_WC, "start_positions": q0, "motions": json.dumps(motions)}
        return {"data": out, "attrs": attrs}

    def record_shard(self, index: int, out_dir: str | Path,
                     progress: Callable[[int], None] | None = None) -> dict:
        """Records shard ``index`` into ``out_dir`` atomically; returns timing stats."""
        out_dir = Path(out_dir)
        final = out_dir / shard_name(index)
        tmp = out_dir / f"{final.name}.partial-{os.getpid()}"
        rec = self.config.recording
        seeds = shard_seed(self.config, index).spawn(rec.trajectories_per_shard)
        t_start, cpu_start = time.time(), time.process_time()
        try:
            meta = shard_metadata(self.config, self.intrinsics, self.X_WC, index)
            with ShardWriter(tmp, meta, rec.compression_level) as writer:
                for j, seed in enumerate(seeds):
                    writer.add_trajectory(j, self.record_trajectory(
                        seed, rec.trajectory_frames, progress))
            os.replace(tmp, final)
            fsync_dir(out_dir)
        except BaseException as e:
            tmp.unlink(missing_ok=True)
            if isinstance(e, OSError):
                full = e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
                raise ShardError(
                    f"Writing {final} failed ({e}); its partial file was removed and finished "
                    "shards are kept. "
                    + ("The disk is full: free space and rerun" if full else "Rerun")
                    + " the same command to resume.") from e
            raise
        return {"index": index, "frames": frames_per_shard(self.config), "start": t_start,
                "end": time.time(), "cpu": time.process_time() - cpu_start}


def shard_metadata(config: StationConfig, intrinsics, X_WC: np.ndarray,
                   index: int | None = None) -> dict:
    """Root attributes of a shard recorded with ``config`` by a camera with ``intrinsics``
    at ``X_WC``."""
    from ..sim.baxter_model import PART_NAMES, RIGHT_ARM_JOINTS

    c = config
    meta = {
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        "config_yaml": dump_yaml(c),
        "seed": int(c.recording.seed),
        "intrinsics": json.dumps(intrinsics.as_dict()),
        "resolution": np.array([intrinsics.height, intrinsics.width]),
        "camera_pose": X_WC,
        "fps": float(c.camera.fps),
        "depth_scale": float(c.recording.depth_scale),
        "part_names": json.dumps(list(PART_NAMES)),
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
        import h5py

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
            if array.ndim == 3:  # images: one chunk per frame, compressed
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


# Reading and checking ----------------------------------------------------------------------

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
    import h5py

    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            meta = {key: _attr(value) for key, value in f.attrs.items()}
            trajectories = {}
            for name in f:
                if name.startswith("trajectory_"):
                    group = f[name]
                    missing = [d for d in FRAME_DATASETS if d not in group]
                    if missing:
                        raise ShardError(f"Shard {path} is corrupt: {name} lacks {missing}. "
                                         "Delete it and rerun the collection to redo it.")
                    trajectories[name] = int(group["time"].shape[0])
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
    return meta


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
            float(meta["depth_scale"]), float(meta["fps"]))


# The config sections that say what a recorded frame means: the scene, the sensor (and its
# noise) and how the arm answers a command. The rest (seeds, lengths, the sampling and
# motion distributions, compression) may differ between the shards of one dataset.
MEANING_SECTIONS = ("model", "arm", "camera", "room", "noise")
NOT_MEANING = ("model.cache_dir", "arm.initial_positions")


@functools.lru_cache(maxsize=64)
def data_meaning(config_yaml: str) -> dict:
    """{dotted key: value} of the settings in a shard's ``config_yaml`` that change what
    its data means; a clean sensor's noise parameters are left out (they are unused)."""
    import yaml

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
    flat["recording.depth_scale"] = config.get("recording", {}).get("depth_scale")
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
            what = ["resolution", "intrinsics", "camera pose", "depth scale", "fps"]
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
    import h5py

    try:
        meta = read_metadata(path)
        H, W = (int(x) for x in meta["resolution"])
        with h5py.File(path, "r") as f:
            for name, T in meta["trajectories"].items():
                group = f[name]
                shapes = {"depth": (T, H, W), "parts": (T, H, W), "link_poses": (T, 7, 4, 4),
                          "time": (T,)}
                for d in FRAME_DATASETS:
                    data = group[d][()]  # decompresses and checks fletcher32
                    want = shapes.get(d, (T, 7))
                    if data.shape != want:
                        return f"{name}/{d} has shape {data.shape}, expected {want}"
                    if data.dtype.kind == "f" and not np.all(np.isfinite(data)):
                        return f"{name}/{d} holds non-finite values"
                    if d == "parts" and data.max(initial=0) > 7:
                        return f"{name}/parts holds part ids above 7"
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


# Collection --------------------------------------------------------------------------------

@dataclasses.dataclass
class CollectResult:
    shards: list[int]            # shards this process is responsible for
    recorded: list[int]          # those recorded now (the others were already there)
    frames_recorded: int
    seconds: float               # wall time of the recording
    recording_fps: float         # frames / (last shard end - first shard start)
    cpu_seconds: float = 0.0     # CPU time the recorders used for these frames


def _check_manifest(out_dir: Path, config: StationConfig, frames: int) -> None:
    """The output directory belongs to one config: refuse to mix two in it."""
    text = dump_yaml(config)
    path = out_dir / MANIFEST
    if path.exists():
        if path.read_text() != text:
            raise ShardError(f"{out_dir} holds data collected with a different config (see "
                             f"{path}). Use another --out directory, or the same config to "
                             "resume.")
        return
    tmp = out_dir / f"{MANIFEST}.partial-{os.getpid()}"
    tmp.write_text(text)
    os.replace(tmp, path)


class ViewError(ValueError):
    """The camera sees too little of the arm to record data; the message says what to
    change."""


MIN_ARM_SHARE = 0.05  # of the image at the reset pose; sim.yaml's view shows about 20%


def check_view(config: StationConfig, station) -> None:
    """ViewError unless the camera sees the arm at the centre of the reset poses
    (``sampling.center``): at least ``MIN_ARM_SHARE`` of the image and every link. A camera
    pointing away would otherwise record shards with no arm in them."""
    from ..config import CameraConfig
    from ..control.tasks import MIN_LINK_PIXELS, link_pixel_counts
    from ..sim.baxter_model import PART_NAMES
    from ..sim.station import joint_limits

    lower, upper = joint_limits(station)
    q = np.clip(config.sampling.center, lower, upper)
    counts = link_pixel_counts(station, station.CreateDefaultContext(), q)
    c = config.camera
    share = counts.sum() / (c.width * c.height)
    hidden = [PART_NAMES[i] for i in np.flatnonzero(counts < MIN_LINK_PIXELS)]
    if share >= MIN_ARM_SHARE and not hidden:
        return
    default = CameraConfig()
    raise ViewError(
        f"the camera sees too little of the arm at the reset pose (sampling.center): "
        f"{share:.1%} of the image is arm (at least {MIN_ARM_SHARE:.0%} needed)"
        + (f", and link(s) {', '.join(hidden)} have fewer than {MIN_LINK_PIXELS} pixels"
           if hidden else "")
        + f". Aim the camera at the arm: now camera.position is {c.position}, camera.target "
        f"{c.target}, camera.reference_focal {c.reference_focal}; the default view has "
        f"{default.position}, {default.target} and {default.reference_focal}. Or move "
        "sampling.center into view.")


LOCK = "collection.lock"


class ShardLocks:
    """Locks on the shards this process is about to record: byte k of ``collection.lock`` in
    the output directory for shard k (``fcntl.lockf``). Two collections into one directory
    then never record the same shard nor delete each other's partial files, while
    ``--shard i/n`` splits still share it. The kernel drops the locks when the process
    ends, ``kill -9`` included, so none is ever stale."""

    def __init__(self, out_dir: Path, indices):
        self.path = Path(out_dir) / LOCK
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        busy = []
        for k in indices:
            try:
                fcntl.lockf(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB, 1, k)
            except OSError as e:
                if e.errno not in (errno.EACCES, errno.EAGAIN):
                    raise
                busy.append(k)
        if busy:
            self.close()
            shown = ", ".join(str(k) for k in busy[:10]) + (" ..." if len(busy) > 10 else "")
            raise ShardError(
                f"Another collection is recording into {out_dir} now: it holds the locks "
                f"({self.path}) of shard(s) {shown}. Wait for it to end and rerun to record "
                "what is left, or split one collection between processes with --shard i/n.")

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # releases every lock of this process on the file
            self._fd = None


def _remove_partials(out_dir: Path, indices) -> None:
    for index in indices:
        for stale in out_dir.glob(f"{shard_name(index)}.partial-*"):
            stale.unlink(missing_ok=True)


_WORKER: dict = {}


def single_threaded_rendering() -> None:
    """Asks Mesa's llvmpipe (the CPU renderer behind EGL) to rasterise in the calling thread.

    Its default worker threads cost more than they give on these tiny images: measured
    here, one recorder ran ~20% faster (about 110 vs 90 frames/s at 60x80), and parallel
    recorders do not fight over the cores. Takes effect only before the first renderer
    of the process is made; an ``LP_NUM_THREADS`` already in the environment wins.
    """
    os.environ.setdefault("LP_NUM_THREADS", "0")


def _worker_init(config, queue) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    single_threaded_rendering()
    _WORKER["parent"] = os.getppid()
    _WORKER["recorder"] = Recorder(config)
    _WORKER["queue"] = queue


class ParentGone(SystemExit):
    """The collecting process died (e.g. ``kill -9``): the worker stops and cleans up."""


def _worker_record(args) -> dict:
    index, out_dir = args
    queue = _WORKER["queue"]
    pending = [0]

    def progress(n):
        pending[0] += n
        if pending[0] >= 30:
            if os.getppid() != _WORKER["parent"]:
                raise ParentGone(1)  # record_shard removes the partial file
            queue.put(pending[0])
            pending[0] = 0

    stats = _WORKER["recorder"].record_shard(index, out_dir, progress)
    if pending[0]:
        queue.put(pending[0])
    return stats


def collect(config: StationConfig, out_dir: str | Path, frames: int, workers: int = 1,
            shard: tuple[int, int] = (0, 1), show_progress: bool = True,
            processes: bool = False) -> CollectResult:
    """Records the shards of a ``frames``-frame collection that belong to ``shard`` = (i, n)
    (every n-th shard from i) into ``out_dir``; finished shards are kept (resume).

    With ``workers`` > 1 (or ``processes``) shards are recorded in spawned worker
    processes, else in this process."""
    from tqdm import tqdm

    config.validate()
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}.")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _check_manifest(out_dir, config, frames)
    i, n = shard
    mine = [k for k in range(num_shards(config, frames)) if k % n == i]
    locks = ShardLocks(out_dir, [k for k in mine if not (out_dir / shard_name(k)).exists()])
    # Under the locks: no other collection can be writing these shards' partial files.
    todo = [k for k in mine if not (out_dir / shard_name(k)).exists()]
    _remove_partials(out_dir, todo)
    per_shard = frames_per_shard(config)
    bar = tqdm(total=len(todo) * per_shard, unit="frame", disable=not show_progress,
               desc=f"shards {len(mine) - len(todo)}/{len(mine)} done", smoothing=0.1)
    stats = []
    t0 = time.time()
    try:
        if not todo:
            pass
        elif not processes and (workers == 1 or len(todo) == 1):
            recorder = Recorder(config)
            check_view(config, recorder.station)
            for k in todo:
                stats.append(recorder.record_shard(k, out_dir, bar.update))
        else:
            from ..sim.station import make_station

            check_view(config, make_station(config))
            stats = _collect_parallel(config, out_dir, todo, workers, bar)
    except BaseException:
        _remove_partials(out_dir, todo)
        raise
    finally:
        bar.close()
        locks.close()
    recorded = sorted(s["index"] for s in stats)
    frames_done = sum(s["frames"] for s in stats)
    span = (max(s["end"] for s in stats) - min(s["start"] for s in stats)) if stats else 0.0
    return CollectResult(shards=mine, recorded=recorded, frames_recorded=frames_done,
                         seconds=time.time() - t0,
                         recording_fps=frames_done / span if span > 0 else 0.0,
                         cpu_seconds=sum(s["cpu"] for s in stats))


def _collect_parallel(config, out_dir: Path, todo: list[int], workers: int, bar) -> list[dict]:
    import multiprocessing as mp
    import queue as queue_module

    ctx = mp.get_context("spawn")
    progress = ctx.Queue()
    pool = ctx.Pool(min(workers, len(todo)), initializer=_worker_init,
                    initargs=(config, progress))
    stats = []
    try:
        pending = pool.imap_unordered(_worker_record, [(k, out_dir) for k in todo])
        while len(stats) < len(todo):
            try:
                while True:
                    bar.update(progress.get_nowait())
            except queue_module.Empty:
                pass
            try:
                stats.append(pending.next(timeout=0.2))
                bar.set_description(f"shard {stats[-1]['index']} done")
            except mp.TimeoutError:
                continue
        try:
            while True:
                bar.update(progress.get_nowait())
        except queue_module.Empty:
            pass
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return stats


# Command line (scripts/collect_data.py) ----------------------------------------------------

def cli_main(argv=None, doc: str | None = None) -> int:
    import argparse

    from ..config import DIAGRAMS_DIR, load_station_config

    parser = argparse.ArgumentParser(description=doc,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"),
                        help="station config (default diagrams/sim.yaml)")
    parser.add_argument("--out", required=True, help="output directory of the shards")
    parser.add_argument("--frames", type=int, help="frames to collect (rounded up to shards)")
    parser.add_argument("--workers", type=int, default=1, help="recording processes")
    parser.add_argument("--shard", default=None,
                        help="i/n: record every n-th shard from i (default RANK/WORLD_SIZE "
                             "from torchrun, else 0/1)")
    parser.add_argument("--verify", action="store_true",
                        help="check every shard in --out and name the bad ones")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    if args.verify:
        try:
            shards = list_shards(args.out)
            bad = verify(args.out)
        except ShardError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if not shards:
            print(f"error: no shards (shard-*.h5) in {args.out}.", file=sys.stderr)
            return 1
        partial = sorted(Path(args.out).glob("*.partial-*"))
        for path, problem in bad.items():
            print(f"BAD {path}: {problem}")
        for path in partial:
            print(f"unfinished {path} (deleted and redone when the collection reruns)")
        print(f"{len(shards) - len([p for p in bad if p in shards])} of {len(shards)} shards "
              f"good in {args.out}.")
        return 1 if bad else 0

    if args.frames is None:
        parser.error("--frames is required unless --verify is given.")
    single_threaded_rendering()
    try:
        config = load_station_config(args.config)
        shard = parse_shard_spec(args.shard)
        result = collect(config, args.out, args.frames, workers=args.workers, shard=shard,
                         show_progress=not args.no_progress)
    except ViewError as e:
        print(f"error: {args.config}: {e}", file=sys.stderr)
        return 2
    except (ShardError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished shards are kept; rerun the same command to resume.",
              file=sys.stderr)
        return 130
    total = num_shards(config, args.frames) * frames_per_shard(config)
    print(f"{len(result.shards)} shards ({len(result.recorded)} recorded now, "
          f"{result.frames_recorded} frames at {result.recording_fps:.1f} frames/s) in "
          f"{args.out}; the whole collection is {total} frames.")
    return 0
