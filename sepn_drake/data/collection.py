"""Collecting a dataset: the shards of an N-frame collection, recorded in this process or
in worker processes, resumable, and its command line (``scripts/collect_data.py``).

A collection of N frames is cut into whole shards (``shards.num_shards``). An interrupted
run (Ctrl-C, ``kill -9``, a full disk) loses the shards in progress and leaves at most a
partial file (a ``kill -9`` during the final write), which the next run of the same command
deletes and redoes.
"""

import argparse
import dataclasses
import errno
import fcntl
import multiprocessing as mp
import os
import queue as queue_module
import signal
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..config import DIAGRAMS_DIR, CameraConfig, StationConfig, dump_yaml, load_station_config
from ..sim.baxter_model import PART_NAMES
from ..sim.station import MIN_LINK_PIXELS, joint_limits, link_pixel_counts, make_station
from .recorder import Recorder, single_threaded_rendering
from .shards import ShardError, frames_per_shard, list_shards, num_shards, shard_name, verify

MANIFEST = "collection.yaml"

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


class _CtrlC:
    """A SIGINT handler that cannot be lost: Python's own raises KeyboardInterrupt wherever
    the main thread is, and one raised inside a weakref callback or ``__del__`` is printed
    and dropped; this one also remembers it, and the loops below check at safe points."""

    def __init__(self):
        self.hit = False

    def __call__(self, signum, frame):
        self.hit = True
        raise KeyboardInterrupt

    def check(self) -> None:
        if self.hit:
            raise KeyboardInterrupt


_CTRL_C = _CtrlC()


def _worker_init(config, queue) -> None:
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
            def progress(n):
                bar.update(n)
                _CTRL_C.check()

            for k in todo:
                stats.append(recorder.record_shard(k, out_dir, progress))
        else:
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
    ctx = mp.get_context("spawn")
    progress = ctx.Queue()
    pool = ctx.Pool(min(workers, len(todo)), initializer=_worker_init,
                    initargs=(config, progress))
    stats = []
    try:
        pending = pool.imap_unordered(_worker_record, [(k, out_dir) for k in todo])
        while len(stats) < len(todo):
            _CTRL_C.check()
            _drain(progress, bar)
            try:
                stats.append(pending.next(timeout=0.2))
                bar.set_description(f"shard {stats[-1]['index']} done")
            except mp.TimeoutError:
                continue
        _drain(progress, bar)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return stats


def _drain(progress, bar) -> None:
    """Moves the frame counts the workers have sent so far onto the progress bar."""
    try:
        while True:
            bar.update(progress.get_nowait())
    except queue_module.Empty:
        pass


# Command line (scripts/collect_data.py) ----------------------------------------------------

COLLECT_USAGE = """
Records training data from the station into HDF5 shards (see docs/data-format.md).

    python scripts/collect_data.py --config diagrams/sim.yaml --out data/sim --frames 200000 \\
        --workers 2
    python scripts/collect_data.py --out data/sim --verify

Rerunning the same command resumes: finished shards are kept, unfinished ones redone.
``--shard i/n`` (or RANK / WORLD_SIZE under torchrun) records every n-th shard from i, so
several processes or machines can share one collection.
"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=COLLECT_USAGE,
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
    return parser


def _verify_main(out: str) -> int:
    try:
        shards = list_shards(out)
        bad = verify(out)
    except ShardError as e:
        print(f"collect_data.py: error: {e}", file=sys.stderr)
        return 2
    if not shards:
        print(f"collect_data.py: error: no shards (shard-*.h5) in {out}.", file=sys.stderr)
        return 1
    for path, problem in bad.items():
        print(f"BAD {path}: {problem}")
    for path in sorted(Path(out).glob("*.partial-*")):
        print(f"unfinished {path} (deleted and redone when the collection reruns)")
    print(f"{len(shards) - len([p for p in bad if p in shards])} of {len(shards)} shards "
          f"good in {out}.")
    return 1 if bad else 0


def _file_in_the_way(out: str) -> Path | None:
    """The file that ``out`` or the nearest existing folder above it is, or None where the
    output directory can be made (or exists)."""
    for path in (Path(out), *Path(out).parents):
        if path.exists():
            return None if path.is_dir() else path
    return None


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.verify:
        return _verify_main(args.out)
    if args.frames is None:
        parser.error("--frames is required unless --verify is given.")
    blocked = _file_in_the_way(args.out)
    if blocked is not None:
        where = "" if blocked == Path(args.out) else f": {blocked}"
        print(f"collect_data.py: error: --out {args.out}{where} is a file, not a directory: "
              "pass the directory for the shards (one that does not exist is made).",
              file=sys.stderr)
        return 2
    single_threaded_rendering()
    _CTRL_C.hit = False
    before = signal.getsignal(signal.SIGINT)
    if before is signal.default_int_handler:  # not ignored (a background job's is)
        signal.signal(signal.SIGINT, _CTRL_C)
    try:
        config = load_station_config(args.config)
        shard = parse_shard_spec(args.shard)
        result = collect(config, args.out, args.frames, workers=args.workers, shard=shard,
                         show_progress=not args.no_progress)
    except ViewError as e:
        print(f"collect_data.py: error: {args.config}: {e}", file=sys.stderr)
        return 2
    except (ShardError, ValueError) as e:
        print(f"collect_data.py: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished shards are kept; rerun the same command to resume.",
              file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGINT, before)
    total = num_shards(config, args.frames) * frames_per_shard(config)
    print(f"{len(result.shards)} shards ({len(result.recorded)} recorded now, "
          f"{result.frames_recorded} frames at {result.recording_fps:.1f} frames/s) in "
          f"{args.out}; the whole collection is {total} frames.")
    return 0
