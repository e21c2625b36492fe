"""Data-collection throughput: ``collect_fps(workers, config_path, frames)``."""

from __future__ import annotations

import copy
import tempfile
from pathlib import Path

from ..config import DIAGRAMS_DIR, load_station_config
from ..data.collection import collect


def collect_stats(workers: int = 1, config_path: str | Path = DIAGRAMS_DIR / "sim.yaml",
                  frames: int = 1200) -> dict:
    """Records about ``frames`` frames with ``workers`` processes; returns the throughput.

    Keys: ``fps`` (frames per wall-clock second, see ``collect_fps``), ``cpu_fps`` (frames
    per CPU-second of one recorder: the rate a worker reaches on a core of its own) and
    ``core_share`` (CPU time over wall time per worker: below 1 when other processes
    compete for the cores, which limits ``fps`` on a shared machine).
    """
    config = copy.deepcopy(load_station_config(config_path))
    shards = 4 * workers
    config.recording.trajectories_per_shard = 2
    config.recording.trajectory_frames = max(2, -(-frames // (2 * shards)))
    with tempfile.TemporaryDirectory(prefix="sepn_collect_fps_") as out:
        result = collect(config, out, frames, workers=workers, show_progress=False,
                         processes=True)
    wall = result.frames_recorded / result.recording_fps
    return {"fps": float(result.recording_fps),
            "cpu_fps": result.frames_recorded / result.cpu_seconds,
            "core_share": result.cpu_seconds / (wall * workers),
            "frames": result.frames_recorded, "workers": workers}


def collect_fps(workers: int = 1, config_path: str | Path = DIAGRAMS_DIR / "sim.yaml",
                frames: int = 1200) -> float:
    """Frames per second that ``workers`` recording processes write into shards.

    Records about ``frames`` frames with the config's motions, rendering, noise and HDF5
    writing, cut into ``4 * workers`` shards of 2 trajectories so every worker stays busy,
    into a temporary directory, in ``workers`` spawned processes (for 1 worker too, so
    both numbers measure the same machinery, with the single-threaded rasterisation that
    ``scripts/collect_data.py`` uses). The rate is frames over the time from the first
    shard's start to the last shard's end: process start-up and model loading (a few
    seconds once per collection) are left out, as they vanish in a long collection.
    The caller's main module must be import-safe (``if __name__ == "__main__":``), as
    the workers are spawned.
    """
    return collect_stats(workers, config_path, frames)["fps"]
