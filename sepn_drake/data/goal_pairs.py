"""Goal pairs: renders of goal configurations and of configurations near each, for the
goal-relative estimator (``learning.goal_relative``), which reads a current image and a goal
image together and gives the links' pose difference.

Each goal is drawn from the station's data distribution (every link well in view); around
it ``per_goal`` current configurations move the six controlled joints (s0..w1) by a mixture
of scales (``OFFSET_MIX``: a fraction of a degree to a few degrees, and far), with w2 held
at the goal's as the servo holds it (``closed_loop.goal_configuration``). On a noisy
station each goal's group shares one camera jitter, as a servo run does, and every render
draws its own depth noise.

A collection is chunk files ``pairs_00000.npz`` ... of ``chunk`` goals each, written
atomically and seeded by (seed, chunk): a rerun skips the chunks that exist, so a cut-off
collection resumes and a collection is regenerated bit for bit. Privileged labels: the
joint angles and the links' true poses (training targets only).
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..config import NUM_JOINTS, ConfigError, load_station_config
from ..files import WriteError, write_atomically, write_failure
from ..sim.station import (
    jitter_camera,
    joint_limits,
    make_station,
    set_arm_positions,
    set_noise_seeds,
    well_in_view,
)
from .sampling import sample_configurations

CONTROLLED = 6  # s0..w1: what a six-joint servo moves
# (share of the currents, half-width in degrees on each controlled joint)
OFFSET_MIX = ((0.35, 1.0), (0.25, 3.0), (0.20, 8.0), (0.20, 35.0))
W2_DRIFT_DEG = 0.3  # the held w2 drifts this little under the PD during a run
# A render's noise frame number: apart from any servo run's and from each other.
FRAME_BASE = 2_000_000


def offsets_deg(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 6) offsets of the controlled joints from the goal, degrees, from ``OFFSET_MIX``."""
    shares = np.array([s for s, _ in OFFSET_MIX])
    scale = np.array([w for _, w in OFFSET_MIX])[rng.choice(len(shares), n, p=shares)]
    return rng.uniform(-1.0, 1.0, (n, CONTROLLED)) * scale[:, None]


def render_chunk(station, config, seed: int, index: int, goals: int, per_goal: int,
                 chunk: int | None = None) -> dict:
    """One chunk: ``goals`` goals and ``per_goal`` currents each (module docstring);
    ``chunk``: the collection's goals a chunk (a last chunk holds fewer), which numbers its
    noise frames apart from every other chunk's."""
    rng = np.random.default_rng([seed, index])
    context = station.CreateDefaultContext()
    lower, upper = joint_limits(station)
    cloud = station.GetOutputPort("camera.point_cloud_image")
    links = station.GetOutputPort("baxter.link_poses_in_camera")
    noisy = config.noise.enabled
    out = {k: [] for k in ("q_goal", "q", "z_goal", "z", "poses_goal", "poses")}

    def render(q, frame):
        set_arm_positions(station, context, q)
        context.SetTime(frame / config.camera.fps)
        return cloud.Eval(context)[2].copy(), links.Eval(context)[:, :3, :].copy()

    frame = FRAME_BASE + index * (chunk or goals) * (per_goal + 1)
    while len(out["q_goal"]) < goals:
        goal = sample_configurations(config.sampling, lower, upper, 1, rng)[0]
        if not well_in_view(station, context, goal):
            continue
        if noisy:
            jitter_camera(station, context, config.noise, rng)
            set_noise_seeds(station, context, int(rng.integers(2**31)), 0)
        qs = np.tile(goal, (per_goal, 1))
        qs[:, :CONTROLLED] += np.radians(offsets_deg(rng, per_goal))
        qs[:, CONTROLLED:] += np.radians(rng.uniform(-W2_DRIFT_DEG, W2_DRIFT_DEG,
                                                     (per_goal, NUM_JOINTS - CONTROLLED)))
        qs = np.clip(qs, lower, upper)
        z_goal, p_goal = render(goal, frame)
        frame += 1
        zs, ps = [], []
        for q in qs:
            z, p = render(q, frame)
            frame += 1
            zs.append(z)
            ps.append(p)
        out["q_goal"].append(goal)
        out["q"].append(qs)
        out["z_goal"].append(z_goal)
        out["z"].append(np.stack(zs))
        out["poses_goal"].append(p_goal)
        out["poses"].append(np.stack(ps))
    arrays = {k: np.stack(v).astype(np.float32) for k, v in out.items()}
    return arrays


def chunk_path(out_dir: Path, index: int) -> Path:
    return Path(out_dir) / f"pairs_{index:05d}.npz"


def collect(config_path: str, out_dir: str, goals: int, per_goal: int, seed: int,
            chunk: int = 25, reverse: bool = False) -> list[Path]:
    """Renders ``goals`` goals in chunks of ``chunk`` into ``out_dir`` (resumes). A chunk
    is the same bytes whoever renders it, so a second process rendering ``reverse``
    shares the work."""
    config = load_station_config(config_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_chunks = -(-goals // chunk)
    todo = [i for i in range(n_chunks) if not chunk_path(out, i).exists()]
    if reverse:
        todo.reverse()
    if todo:
        station = make_station(config, render_hidden_bodies=False)
        for i in tqdm(todo, desc=f"goal pairs -> {out}", unit="chunk"):
            if chunk_path(out, i).exists():  # another process rendered it meanwhile
                continue
            n = min(chunk, goals - i * chunk)
            arrays = render_chunk(station, config, seed, i, n, per_goal, chunk)
            arrays["seed"] = np.array([seed, i])
            buffer = io.BytesIO()
            np.savez(buffer, **arrays)
            # unique: two processes sharing a folder may render the same chunk at once
            write_atomically(chunk_path(out, i), buffer.getvalue(), unique=True)
    return [chunk_path(out, i) for i in range(n_chunks)]


def load_pairs(out_dir: str | Path, chunks: int | None = None) -> dict:
    """The first ``chunks`` chunks of a collection (every one: None), concatenated over
    goals; a collection with fewer is an error, so a run reads the same pairs every time."""
    paths = sorted(Path(out_dir).glob("pairs_*.npz"))
    if chunks is not None:
        missing = [chunk_path(out_dir, i) for i in range(chunks)
                   if not chunk_path(out_dir, i).exists()]
        if missing:
            raise FileNotFoundError(f"goal pairs: {out_dir} lacks {len(missing)} of its first "
                                    f"{chunks} chunks ({missing[0].name}, ...): rerun its "
                                    "collection to finish it")
        paths = [chunk_path(out_dir, i) for i in range(chunks)]
    if not paths:
        raise FileNotFoundError(f"goal pairs: no pairs_*.npz in {out_dir}; collect them with "
                                "python -m sepn_drake.data.goal_pairs")
    parts = [dict(np.load(p)) for p in paths]
    seeds = {int(p["seed"][0]) for p in parts}
    shapes = {p["z"].shape[1:] for p in parts}
    if len(seeds) > 1 or len(shapes) > 1:
        raise ValueError(f"goal pairs: {out_dir} mixes collections (seeds {sorted(seeds)}, "
                         f"renders a goal {sorted(s[0] for s in shapes)}): give each "
                         "collection its own folder")
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "seed"}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sepn_drake.data.goal_pairs",
        description="Render goal images and images near each goal (the goal-relative "
                    "estimator's training pairs); resumes a cut-off collection.")
    parser.add_argument("--config", required=True, help="station YAML (diagrams/sim.yaml)")
    parser.add_argument("--out", required=True, help="folder for the pairs_*.npz chunks")
    parser.add_argument("--goals", type=int, default=1500)
    parser.add_argument("--per-goal", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk", type=int, default=25, help="goals a chunk file")
    parser.add_argument("--reverse", action="store_true",
                        help="render the chunks last first (a second process on one folder)")
    args = parser.parse_args(argv)
    try:
        collect(args.config, args.out, args.goals, args.per_goal, args.seed, args.chunk,
                args.reverse)
    except (ConfigError, FileNotFoundError, ValueError) as e:
        print(f"goal_pairs: {e}", file=sys.stderr)
        return 2
    except WriteError as e:
        line = write_failure(e, "every finished chunk is kept", "to render only the others")
        print(f"goal_pairs: {line}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
