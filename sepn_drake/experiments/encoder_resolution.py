"""Pose resolution near a development set's goals (``learning.pose_resolution``) of
SE3-Pose-Net checkpoints as the servo encodes (``LearnedPoses``: its precision policy and
runtime), beside the true link poses': the rows of ``scripts/evaluate.py``'s
``pose_resolution.json`` and ``.md``."""

import json
from pathlib import Path

import numpy as np

from ..control.servo_models import LearnedPoses
from ..files import write_atomically
from ..learning.checkpoints import check_checkpoint, load_model
from ..learning.pose_resolution import pose_resolution, render_near_goals, true_pose_resolution
from ..sim.camera import CameraGeometry
from ..task_set import load_tasks


def resolution_rows(checkpoints: list[str], station_config, tasks_path,
                    samples: int = 32) -> list[dict]:
    """Pose resolution near the goals of the tasks in ``tasks_path`` (``pose_resolution``)
    for each SE3-Pose-Net checkpoint made for the station's camera, as the servo encodes
    (``LearnedPoses``), and for the true link poses; the renders are shared. Every
    checkpoint is read before anything is rendered."""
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
    goals = [t.goal for t in load_tasks(tasks_path)]
    renders = render_near_goals(station_config, goals, samples)
    rows = [{"model": "true link poses", "checkpoint": "-", "tasks": str(tasks_path),
             **true_pose_resolution(renders)}]
    for path, (kind, encoder) in encoders.items():
        rows.append({"model": kind, "checkpoint": str(path), "tasks": str(tasks_path),
                     "precision": encoder.precision.name,
                     **pose_resolution(lambda P, Q, e=encoder: np.stack(
                         [e(p, q) for p, q in zip(P, Q)]), renders)})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def resolution_markdown(rows: list[dict]) -> str:
    head = ("| model | checkpoint | precision | linear share | RMS s0 | s1 | e0 | e1 | w0 | w1 |"
            " worst (deg) |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        lines.append(f"| {r['model']} | `{Path(r['checkpoint']).name}` | "
                     f"{r.get('precision', '-')} | {r['linear_share']:.2f} | "
                     + " | ".join(f"{v:.2f}" for v in r["rms_deg"])
                     + f" | {r['worst_rms_deg']:.2f} |")
    return "\n".join(lines) + "\n"


def write_resolution(checkpoints: list[str], station_config, tasks_path, out_dir) -> list[dict]:
    """``resolution_rows`` written to ``out_dir`` as pose_resolution.json and .md."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = resolution_rows(checkpoints, station_config, tasks_path)
    write_atomically(out / "pose_resolution.json", json.dumps(rows, indent=1))
    write_atomically(out / "pose_resolution.md", resolution_markdown(rows))
    return rows
