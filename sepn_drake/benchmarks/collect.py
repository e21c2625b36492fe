"""Data-collection throughput: ``collect_fps(workers, config_path, frames)``."""

from __future__ import annotations

import copy
import tempfile
from pathlib import Path

from ..config import DIAGRAMS_DIR, load_station_config
from ..recording import collect


def collect_fps(workers: int = 1, config_path: str | Path = DIAGRAMS_DIR / "sim.yaml",
                frames: int = 1200) -> float:
    """Frames per second that ``workers`` recording processes write into shards.

    Records about ``frames`` frames with the config's motions, rendering, noise and HDF5
    writing, cut into ``4 * workers`` shards of 2 trajectories so every worker stays busy,
    into a temporary directory. The rate is frames over the time from the first shard's
    start to the last shard's end: process start-up and model loading (a few seconds
    once per collection) are left out, as they vanish in a long collection.
    """
    config = copy.deepcopy(load_station_config(config_path))
    shards = 4 * workers
    config.recording.trajectories_per_shard = 2
    config.recording.trajectory_frames = max(2, -(-frames // (2 * shards)))
    with tempfile.TemporaryDirectory(prefix="sepn_collect_fps_") as out:
        result = collect(config, out, frames, workers=workers, show_progress=False)
    return float(result.recording_fps)
