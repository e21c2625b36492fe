"""A shard's frames stored so that a training pair reads without decompressing anything.

A recorded shard holds each frame gzip-compressed, and its part moments (7 x 4 x H x W
floats, zero wherever a part is absent) dominate a pair's read: ~0.5 MB to inflate for
~20 KB of non-zero values. The frame cache is a folder beside the shards,
``<root>/frame_cache/<shard stem>/``, with each trajectory's arrays as plain ``.npy`` files
that ``FramePairDataset`` memory-maps (so two training processes share one copy in the page
cache), and the part moments sparse: their non-zero (part, pixel) entries and where each
frame's entries start. Every value is the shard's own, bit for bit: a batch read from the cache is
the batch read from the shard.

    python -m sepn_drake.data.frame_cache data/sim            # build what is missing
    python -m sepn_drake.data.frame_cache data/sim --check    # say what is missing or stale

A shard's cache is written into a temporary folder and renamed into place when whole, and
carries the shard's size and modification time: a cache whose shard changed is stale and
is not read (rebuild it).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from ..sim.resize import sparse_part_moments
from .shards import ShardError, list_shards

CACHE_DIR = "frame_cache"
CACHE_FORMAT = 1
# The arrays a training pair reads (FramePairDataset), the moments stored sparse.
DENSE = ("points", "parts", "noisy_points", "noisy_parts", "position", "link_poses",
         "object_pose")  # the object's only in an object scene's shards
SPARSE = ("part_moments", "noisy_part_moments")
PAIR_ARRAYS = DENSE + SPARSE


def cache_path(shard: Path) -> Path:
    return shard.parent / CACHE_DIR / shard.stem


def _stamp(shard: Path) -> dict:
    st = shard.stat()
    return {"format": CACHE_FORMAT, "shard": shard.name, "size": st.st_size,
            "mtime_ns": st.st_mtime_ns}


def is_current(shard: Path) -> bool:
    """Whether ``shard`` has a whole cache made from it as it is now."""
    stamp = cache_path(shard) / "stamp.json"
    try:
        return json.loads(stamp.read_text()) == _stamp(shard)
    except (OSError, ValueError):
        return False


class SparseMoments:
    """One trajectory's cached moments: ``moments.frame(t)`` is frame t's (index, value)
    (``resize.sparse_part_moments``), ``moments.shape`` a frame's dense (K, C, H, W)."""

    def __init__(self, folder: Path, name: str, shape: tuple):
        self.index = np.load(folder / f"{name}.index.npy", mmap_mode="r")
        self.value = np.load(folder / f"{name}.value.npy", mmap_mode="r")
        self.offset = np.load(folder / f"{name}.offset.npy", mmap_mode="r")
        self.shape = tuple(shape)

    def __len__(self) -> int:
        return len(self.offset) - 1

    def frame(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = int(self.offset[t]), int(self.offset[t + 1])
        return np.array(self.index[lo:hi]), np.array(self.value[lo:hi])


def open_trajectory(shard: Path, name: str) -> dict:
    """The cached arrays of trajectory ``name`` of ``shard``, as the shard's group would
    give them (memory-mapped ``.npy`` and ``SparseMoments``)."""
    folder = cache_path(shard) / name
    meta = json.loads((folder / "shapes.json").read_text())
    arrays = {k: np.load(folder / f"{k}.npy", mmap_mode="r") for k in DENSE
              if (folder / f"{k}.npy").exists()}
    for k in SPARSE:
        if k in meta:
            arrays[k] = SparseMoments(folder, k, meta[k])
    return arrays


def _save(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as f:
        np.save(f, array)


def build_shard(shard: Path) -> bool:
    """Writes ``shard``'s cache unless a current one exists; True when it wrote one."""
    shard = Path(shard)
    if is_current(shard):
        return False
    final = cache_path(shard)
    final.parent.mkdir(exist_ok=True)
    tmp = final.with_name(f"{final.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with h5py.File(shard, "r") as f:
            for name in f:
                g, folder = f[name], tmp / name
                folder.mkdir(parents=True)
                shapes = {}
                for k in DENSE:
                    if k in g:
                        _save(folder / f"{k}.npy", g[k][...])
                for k in SPARSE:
                    if k in g:
                        moments = g[k][...]
                        shapes[k] = list(moments.shape[1:])
                        for part, array in zip(("index", "value", "offset"),
                                               sparse_part_moments(moments), strict=True):
                            _save(folder / f"{k}.{part}.npy", array)
                (folder / "shapes.json").write_text(json.dumps(shapes))
        (tmp / "stamp.json").write_text(json.dumps(_stamp(shard)))
        shutil.rmtree(final, ignore_errors=True)  # a stale cache
        try:
            os.rename(tmp, final)
        except OSError:  # another process renamed its own copy first: keep that one
            if not is_current(shard):
                raise
    except OSError as e:
        raise ShardError(f"Building the frame cache of {shard} failed ({e}); nothing was "
                         f"left under {final}. Free disk space (it needs about a tenth of the "
                         "shard's uncompressed size) or run without the cache.") from e
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return True


def _build_one(path: str) -> bool:
    return build_shard(Path(path))


def build(root: str | Path, workers: int = 1, progress: bool = True) -> int:
    """Builds the caches of ``root``'s shards that are missing or stale, in ``workers``
    processes; returns how many it wrote."""
    todo = [p for p in list_shards(root) if not is_current(p)]
    bar = tqdm(total=len(todo), desc="frame cache", disable=not progress or not todo)
    written = 0
    if workers > 1 and len(todo) > 1:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for wrote in pool.imap_unordered(_build_one, map(str, todo)):
                written += wrote
                bar.update(1)
    else:
        for p in todo:
            written += build_shard(p)
            bar.update(1)
    bar.close()
    return written


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", help="a folder of shards (scripts/collect_data.py --out)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--check", action="store_true",
                        help="build nothing: list the shards without a current cache")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        shards = list_shards(args.root)
    except ShardError as e:
        parser.error(str(e))
    if not shards:
        parser.error(f"no shards (shard-*.h5) in {args.root}")
    if args.check:
        stale = [p for p in shards if not is_current(p)]
        for p in stale:
            print(f"no current cache: {p}")
        print(f"{len(shards) - len(stale)} of {len(shards)} shards cached")
        return 1 if stale else 0
    written = build(args.root, args.workers, not args.no_progress)
    print(f"{written} shard caches written, {len(shards)} in {Path(args.root) / CACHE_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
