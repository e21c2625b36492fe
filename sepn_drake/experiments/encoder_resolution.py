"""Pose resolution near a development set's goals (``learning.pose_resolution``) of
SE3-Pose-Net checkpoints as the servo encodes (``LearnedPoses``: its precision policy and
runtime), and of goal-relative estimators as the servo reads them, beside the true link
poses': the rows of ``scripts/evaluate.py``'s ``pose_resolution.json`` and ``.md``.

Beside each resolution, from a second, larger set of renders: the per-goal linear
read-out of the poses (``local_readout``: what the poses hold, however bumpy), and each
joint's slope over the local residual (``slope_over_residual``: whether a Gauss-Newton
step can follow it); and a row for the read-out of the 60x80 depth pixels themselves."""

import json
from pathlib import Path

import numpy as np

from ..control.servo_models import GoalRelativeGoal, LearnedPoses
from ..files import write_atomically
from ..learning.checkpoints import check_checkpoint, load_model
from ..learning.goal_relative import load_goal_relative
from ..learning.pose_resolution import (
    encode_renders,
    local_readout,
    render_near_goals,
    resolution_of_poses,
    slope_over_residual,
)
from ..sim.camera import CameraGeometry
from ..task_set import load_tasks


def _goal_relative_poses(estimator: GoalRelativeGoal, points: np.ndarray) -> np.ndarray:
    """(N + 1, 36): for each render (index 0 the goal), minus the estimated difference to
    the goal of links s0..w1 (positions m, rotation vectors rad): the estimator's own
    poses relative to the goal, the vector the servo's step follows."""
    return np.array([-np.concatenate(estimator.difference(p, points[0])[:2], axis=1).ravel()
                     for p in points])


def _measures(renders: dict, readout_renders: dict, poses, readout_poses) -> dict:
    """Resolution on ``renders``; the read-out and slopes on ``readout_renders``."""
    flat = lambda x: np.asarray(x).reshape(*np.shape(x)[:2], -1)  # noqa: E731
    return {**resolution_of_poses(renders["dq"], flat(poses)),
            "readout_rms_deg": local_readout(readout_renders["dq"], flat(readout_poses)),
            "slope_over_residual": slope_over_residual(readout_renders["dq"],
                                                       flat(readout_poses))}


def resolution_rows(checkpoints: list[str], station_config, tasks_path,
                    samples: int = 32, readout_samples: int = 120,
                    goal_relative: list[str] = ()) -> list[dict]:
    """Pose resolution near the goals of the tasks in ``tasks_path`` (``pose_resolution``)
    for each SE3-Pose-Net checkpoint made for the station's camera, as the servo encodes
    (``LearnedPoses``), for each goal-relative estimator checkpoint in ``goal_relative``,
    and for the true link poses; beside each, the read-out and slopes (module docstring)
    on ``readout_samples`` renders a goal, and the pixels' read-out. The renders are
    shared. Every checkpoint is read before anything is rendered."""
    K = CameraGeometry.from_config(station_config.camera).model
    encoders = {}
    for path in checkpoints:
        model, checkpoint = load_model(path)
        if not hasattr(model, "poses"):
            continue
        if tuple(checkpoint["resolution"]) != (K.height, K.width):
            print(f"pose resolution: {path} skipped, trained at {checkpoint['resolution']}, "
                  f"the station ({station_config.camera.height}x{station_config.camera.width}"
                  ") gives another image: pass its --config", flush=True)
            continue
        check_checkpoint(checkpoint, (K.height, K.width), K, where=str(path))  # same camera
        encoders[path] = (checkpoint["model_config"]["kind"], LearnedPoses(model))
    estimators = {path: GoalRelativeGoal(load_goal_relative(path)[0]) for path in goal_relative}
    goals = [t.goal for t in load_tasks(tasks_path)]
    renders = render_near_goals(station_config, goals, samples)
    readout = render_near_goals(station_config, goals, readout_samples, seed=1)
    tasks = str(tasks_path)
    rows = [{"model": "true link poses", "checkpoint": "-", "tasks": tasks,
             **_measures(renders, readout, renders["true_poses"], readout["true_poses"])},
            {"model": "60x80 depth pixels (read-out only)", "checkpoint": "-", "tasks": tasks,
             "readout_rms_deg": local_readout(readout["dq"], readout["points"][:, :, 2])}]
    for path, (kind, encoder) in encoders.items():
        rows.append({"model": kind, "checkpoint": str(path), "tasks": tasks,
                     "precision": encoder.precision.name,
                     **_measures(renders, readout, encode_renders(encoder, renders),
                                 encode_renders(encoder, readout))})
        print(json.dumps(rows[-1]), flush=True)
    for path, estimator in estimators.items():
        def estimate(r, e=estimator):
            return np.array([_goal_relative_poses(e, P) for P in r["points"]])

        rows.append({"model": "goal-relative estimator", "checkpoint": str(path),
                     "tasks": tasks, "precision": "fp32",
                     **_measures(renders, readout, estimate(renders), estimate(readout))})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def resolution_markdown(rows: list[dict]) -> str:
    joints = "(s0 s1 e0 e1 w0 w1)"
    head = (f"| model | checkpoint | precision | linear share | resolution RMS {joints} | worst "
            f"(deg) | read-out RMS {joints} (median; worst) | slope / residual {joints} |")
    lines = [head, "|" + "---|" * 8]

    def cells(values, digits=2):
        return " ".join(f"{v:.{digits}f}" for v in values)

    for r in rows:
        res = (f"{r['linear_share']:.2f} | {cells(r['rms_deg'])} | {r['worst_rms_deg']:.2f}"
               if "rms_deg" in r else "- | - | -")
        readout = r.get("readout_rms_deg")
        readout = (f"{cells(readout['rms_deg'])}; {cells(readout['worst_rms_deg'])}"
                   if readout else "-")
        slope = cells(r["slope_over_residual"], 1) if "slope_over_residual" in r else "-"
        lines.append(f"| {r['model']} | `{Path(r['checkpoint']).name}` | "
                     f"{r.get('precision', '-')} | {res} | {readout} | {slope} |")
    return "\n".join(lines) + "\n"


def write_resolution(checkpoints: list[str], station_config, tasks_path, out_dir,
                     goal_relative: list[str] = (), readout_samples: int = 120) -> list[dict]:
    """``resolution_rows`` written to ``out_dir`` as pose_resolution.json and .md."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = resolution_rows(checkpoints, station_config, tasks_path,
                           readout_samples=readout_samples, goal_relative=goal_relative)
    write_atomically(out / "pose_resolution.json", json.dumps(rows, indent=1))
    write_atomically(out / "pose_resolution.md", resolution_markdown(rows))
    return rows
