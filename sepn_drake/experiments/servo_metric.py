"""A state-dependent metric for the servo's pose residual (issue 33): the metric bank and
its measure.

Near a goal an SE3-Pose-Net's pose map is bumpy at the scale of a degree; weighting the
residual by the inverse of the encoder's local residual covariance there resolves the
joints far better than plain least squares (``studies/servo_metric/README.md``, "Why a
metric: whitening at the goal"), but that covariance depends on where the arm is. So:

- ``build``: at B bank configurations drawn from the station's data distribution
  (``sampling``; every link in view as ``tasks._task_set`` keeps them; a seed of its own,
  never a task file's goals) the station renders N moves of up to ``max_deg`` of the six
  controlled joints (``render_near_goals``), the servo's encoder (``LearnedPoses``, fp32)
  encodes them, dP ~ dq J + b is fit and the residual covariance C taken. Each entry keeps
  the encoder's poses at the configuration (the key) and W = (C + s tr(C) I)^(-1/2), the
  shrinkage s chosen on the bank itself (leave-one-out: each entry's joints recovered
  through the metric its nearest other entries give). One .npz (``control.servo_models.
  PoseMetric`` reads it), with the checkpoint's path and sha256, seed and settings.
- ``measure``: at a development set's goals, the joints recovered through the local
  Jacobian (fit on one set of renders, recovered on another), plain, weighted by the bank's
  looked-up metric (from the goal's encoded poses only), by the goal's own covariance (the
  bound) and by one metric pooled over the bank.

``python -m sepn_drake.experiments.servo_metric build --out outputs/metrics/x.npz`` and
``... measure --bank x.npz --tasks diagrams/tasks_dev_seed8.yaml --out results.json``.
"""

import argparse
import hashlib
import io
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..config import DIAGRAMS_DIR, ConfigError, load_station_config
from ..control.servo_models import LearnedPoses, PoseMetric, mean_whitening
from ..data.sampling import sample_configurations
from ..files import WriteError, write_atomically, write_failure
from ..learning.checkpoints import CheckpointError, load_model
from ..learning.pose_resolution import (
    CONTROLLED_JOINTS,
    cross_fitted_errors,
    encode_renders,
    local_fit,
    recover,
    render_near_goals,
    rms_deg,
)
from ..sim.station import joint_limits, make_station, well_in_view
from ..task_set import TaskError, load_tasks

JOINT_NAMES = ("s0", "s1", "e0", "e1", "w0", "w1")
SHRINKS = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2)


def bank_configurations(station_config, n: int, seed: int) -> np.ndarray:
    """(n, 7) configurations from the data distribution (``sampling``), each kept where
    every link is well in view (3 x MIN_LINK_PIXELS, as the task sets)."""
    station = make_station(station_config)
    context = station.CreateDefaultContext()
    lower, upper = joint_limits(station)
    rng = np.random.default_rng(seed)
    kept = []
    while len(kept) < n:
        q = sample_configurations(station_config.sampling, lower, upper, 1, rng)[0]
        if well_in_view(station, context, q):
            kept.append(q)
    return np.array(kept)


def whitening(cov: np.ndarray, shrink: float) -> np.ndarray:
    """(C + shrink tr(C) I)^(-1/2), symmetric: directions with no spread weighted finitely."""
    m = len(cov)
    shrunk = 0.5 * (cov + cov.T) + shrink * max(float(np.trace(cov)), 1e-300) * np.eye(m)
    values, vectors = np.linalg.eigh(shrunk)
    return (vectors / np.sqrt(np.clip(values, 1e-300, None))) @ vectors.T


def _split_recovery(dq, dp, W=None) -> np.ndarray:
    """Cross-fitted per-joint RMS (deg): J from one half, joints recovered on the other."""
    return rms_deg(cross_fitted_errors(dq, dp, W))


def choose_shrink(keys, covs, dq, dps, neighbours: int, shrinks=SHRINKS) -> tuple:
    """The shrinkage whose leave-one-out metric (each entry's ``neighbours`` nearest OTHER
    entries' whitening, averaged as ``PoseMetric`` does) recovers the bank's own joints best
    (the median over entries of the RMS over all joints), each entry's J fit on one half
    of its renders and its joints recovered on the other; and the table per shrinkage."""
    distance = np.linalg.norm(keys[:, None] - keys[None], axis=2)
    np.fill_diagonal(distance, np.inf)
    near = np.argsort(distance, axis=1, kind="stable")[:, :neighbours]
    table = {}
    for shrink in shrinks:
        Ws = np.array([whitening(c, shrink) for c in covs])
        per_entry = []
        for i in range(len(keys)):
            per_entry.append(_split_recovery(dq[i], dps[i], mean_whitening(Ws[near[i]])))
        per_entry = np.array(per_entry)
        table[shrink] = {"median_rms_deg": np.median(per_entry, axis=0).round(3).tolist(),
                         "score": float(np.median(np.sqrt((per_entry ** 2).mean(axis=1))))}
    best = min(table, key=lambda s: table[s]["score"])
    return best, table


def file_sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save_bank(out, keys, whitening_matrices, covariances, configurations, info: dict) -> None:
    """The bank as one .npz, written atomically: ``keys`` (B, m), ``whitening`` and
    ``covariance`` (B, m, m), ``configurations`` (B, 7), float32, and each of ``info``'s
    values (str, int, float) as a 0-d array (``PoseMetric.info`` reads them back)."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, keys=np.asarray(keys, np.float32),
                        whitening=np.asarray(whitening_matrices, np.float32),
                        covariance=np.asarray(covariances, np.float32),
                        configurations=np.asarray(configurations, np.float32),
                        **{k: np.array(v) for k, v in info.items()})
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    write_atomically(out, buffer.getvalue())


def build_bank(checkpoint, station_config, config_path, out, entries: int = 150,
               samples: int = 40, seed: int = 3301, max_deg: float = 1.0,
               neighbours: int = 3) -> dict:
    """The metric bank (module docstring), written atomically to ``out``; returns its
    settings and the shrinkage table."""
    started = time.time()
    model, _ = load_model(checkpoint)
    encoder = LearnedPoses(model, "fp32")
    configs = bank_configurations(station_config, entries, seed)
    renders = render_near_goals(station_config, configs, samples, max_deg, seed=seed + 1)
    poses = encode_renders(encoder, renders)
    dq = renders["dq"]
    dps = poses[:, 1:] - poses[:, :1]
    covs = np.array([local_fit(d, p)[2] for d, p in zip(dq, dps)])
    keys = poses[:, 0]
    shrink, table = choose_shrink(keys, covs, dq, dps, neighbours)
    Ws = np.array([whitening(c, shrink) for c in covs])
    info = {"checkpoint": str(checkpoint), "checkpoint_sha256": file_sha256(checkpoint),
            "station_config": str(config_path), "seed": seed, "entries": entries,
            "samples": samples, "max_deg": max_deg, "joints": CONTROLLED_JOINTS,
            "encoder_precision": "fp32", "shrink": shrink, "shrink_neighbours": neighbours,
            "shrink_table": json.dumps({str(k): v for k, v in table.items()})}
    save_bank(out, keys, Ws, covs, configs, info)
    info["seconds"] = round(time.time() - started, 1)
    info["shrink_table"] = table
    return info


def measure(checkpoint, bank_path, station_config, tasks_path, fit: int = 150,
            test: int = 150, neighbours: int = 3, seed: int = 8801) -> dict:
    """Per-joint recovery RMS (deg; median and worst over the goals) through the local
    Jacobian at the goals of ``tasks_path``: J and b fit on ``fit`` renders, the joints
    recovered on ``test`` others, plain, by the bank's metric (looked up from the goal's
    encoded poses), by the goal's own (fit renders') covariance with the bank's shrinkage
    (the bound), and by one metric pooled over the bank (its mean covariance)."""
    started = time.time()
    model, _ = load_model(checkpoint)
    encoder = LearnedPoses(model, "fp32")
    metric = PoseMetric.load(bank_path, neighbours)
    if metric.info["checkpoint_sha256"] != file_sha256(checkpoint):
        raise ValueError(f"metric bank {bank_path} was made for another checkpoint.")
    shrink = float(metric.info["shrink"])
    with np.load(bank_path) as bank:
        pooled = whitening(bank["covariance"].astype(np.float64).mean(axis=0), shrink)
    goals = [t.goal for t in load_tasks(tasks_path)]
    renders = render_near_goals(station_config, goals, fit + test, 1.0, seed=seed)
    poses = encode_renders(encoder, renders)
    rows = {"plain": [], "bank metric": [], "goal's own covariance (bound)": [],
            "pooled over the bank": [], "bank metric, 1 neighbour": []}
    nearest_distance = []
    one = PoseMetric.load(bank_path, 1)
    for d, p in zip(renders["dq"], poses):
        dp = p[1:] - p[0]
        J, b, cov = local_fit(d[:fit], dp[:fit])
        weights = {"plain": None, "bank metric": metric.lookup(p[0]),
                   "goal's own covariance (bound)": whitening(cov, shrink),
                   "pooled over the bank": pooled,
                   "bank metric, 1 neighbour": one.lookup(p[0])}
        for name, W in weights.items():
            rows[name].append(rms_deg(recover(J, b, dp[fit:], W) - d[fit:]))
        nearest_distance.append(float(np.linalg.norm(metric.keys - p[0], axis=1).min()))
    table = {name: {"median_rms_deg": dict(zip(JOINT_NAMES, np.median(r, axis=0).round(3)
                                               .tolist())),
                    "worst_rms_deg": dict(zip(JOINT_NAMES, np.max(r, axis=0).round(3)
                                              .tolist()))}
             for name, r in ((k, np.array(v)) for k, v in rows.items())}
    return {"checkpoint": str(checkpoint), "bank": str(bank_path), "tasks": str(tasks_path),
            "goals": len(goals), "fit_renders": fit, "test_renders": test, "seed": seed,
            "neighbours": neighbours, "shrink": shrink,
            "median_nearest_key_distance": round(float(np.median(nearest_distance)), 4),
            "recovery": table, "seconds": round(time.time() - started, 1)}


def recovery_markdown(result: dict) -> str:
    head = " | ".join(JOINT_NAMES)
    lines = [f"| recovery (median / worst RMS, deg) | {head} |", "|---|" + "---|" * 6]
    for name, r in result["recovery"].items():
        cells = " | ".join(f"{r['median_rms_deg'][j]:.2f} / {r['worst_rms_deg'][j]:.2f}"
                           for j in JOINT_NAMES)
        lines.append(f"| {name} | {cells} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("build", "measure"):
        p = sub.add_parser(name)
        p.add_argument("--checkpoint", default="models/checkpoints/wrist/sepn_relative100.pt")
        p.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"))
        p.add_argument("--neighbours", type=int, default=3)
        p.add_argument("--out", required=True)
    b = sub.choices["build"]
    b.add_argument("--entries", type=int, default=150)
    b.add_argument("--samples", type=int, default=40)
    b.add_argument("--seed", type=int, default=3301)
    b.add_argument("--max-deg", type=float, default=1.0)
    m = sub.choices["measure"]
    m.add_argument("--bank", required=True)
    m.add_argument("--tasks", required=True)
    m.add_argument("--fit", type=int, default=150)
    m.add_argument("--test", type=int, default=150)
    m.add_argument("--seed", type=int, default=8801)
    args = parser.parse_args(argv)
    try:
        _run(args)
    except WriteError as e:
        sys.exit("servo_metric: " + write_failure(e, "nothing else was written",
                                                  "to build or measure again"))
    except (CheckpointError, ConfigError, TaskError, ValueError, OSError) as e:
        sys.exit(f"servo_metric: {e}")


def _run(args) -> None:
    station_config = load_station_config(args.config)
    if args.command == "build":
        info = build_bank(args.checkpoint, station_config, args.config, args.out,
                          args.entries, args.samples, args.seed, args.max_deg,
                          args.neighbours)
        print(json.dumps(info, indent=1))
        return
    result = measure(args.checkpoint, args.bank, station_config, args.tasks, args.fit,
                     args.test, args.neighbours, args.seed)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(out, json.dumps(result, indent=1))
    print(recovery_markdown(result))
    print(json.dumps({k: v for k, v in result.items() if k != "recovery"}))


if __name__ == "__main__":
    main()
