"""The finisher and its far-stall recovery measured alone (``scripts/evaluate.py
--own-moves TASKS``), through the closed loop with the pose step skipped
(``own_moves.first``): at each goal of a task file,

- the finisher from starts goal + U(+-E) degrees on the six controlled joints (E = 2, 5,
  10; the recovery off), and
- the recovery from far stalls: w0 30-90 degrees off (either side), the other five joints
  U(+-2) (the recovery on),

clean and noisy. Each is an ordinary sweep folder (resumable, ``summary.md``); the table
(``own_moves.md``, ``own_moves.json``) gives the success count, how often the recovery
fired and brought the run home, and the per-joint final errors (median / worst).
"""

import json
from pathlib import Path

import numpy as np

from ..config import DIAGRAMS_DIR, dump_yaml
from ..files import write_atomically
from ..sim.baxter_model import PART_NAMES
from ..task_set import ServoTask, TaskSet, load_tasks
from . import sweep

STARTS_DEG = (2.0, 5.0, 10.0)
FAR_DEG = (30.0, 90.0)
FAR_OTHERS_DEG = 2.0
W0 = 4
CONTROLLED = list(range(6))  # a depth-only servo's joints, w2 held


def start_tasks(tasks: list[ServoTask], spread_deg: float, far: bool, seed: int = 0,
                limits=None, station=None) -> TaskSet:
    """One task a goal: the goal with w2 held at the task's start (the servo's own goal),
    the start drawn about it (seeded by the goal's index and the measure); with a
    ``station``, drawn again (up to 50 times) until every link is in view there."""
    out = []
    for i, task in enumerate(tasks):
        rng = np.random.default_rng([seed, i, int(round(10 * spread_deg)), int(far)])
        goal = np.asarray(task.goal, float).copy()
        goal[6] = task.start[6]
        name = f"{task.name}_{'far' if far else 'pm'}{spread_deg:g}"
        for _ in range(50):
            start = goal.copy()
            start[CONTROLLED] += np.radians(rng.uniform(-spread_deg, spread_deg,
                                                        len(CONTROLLED)))
            if far:
                start[W0] = goal[W0] + np.radians(rng.choice([-1.0, 1.0])
                                                  * rng.uniform(*FAR_DEG))
            if limits is not None:
                start = np.clip(start, limits[0] + 0.02, limits[1] - 0.02)
            candidate = ServoTask(name=name, start=start.round(6).tolist(),
                                  goal=goal.round(6).tolist())
            if station is None or _in_view(station, candidate):
                break
        out.append(candidate)
    return TaskSet(seed=seed, tasks=out)


def _in_view(station, task: ServoTask) -> bool:
    from ..task_set import TaskError
    from .tasks import check_task

    try:
        check_task(station, task)
    except TaskError:
        return False
    return True


def _summary(records: list[dict]) -> dict:
    final = np.asarray([r["final_joint_error_deg"] for r in records])[:, CONTROLLED]
    return {"runs": len(records), "success": int(sum(r["success"] for r in records)),
            "recovery_fired": int(sum(bool(r.get("own_moves_recovered")) for r in records)),
            "recovery_home": int(sum(bool(r.get("own_moves_recovered")) and r["success"]
                                     for r in records)),
            "median_deg": np.median(final, 0).round(2).tolist(),
            "worst_deg": final.max(0).round(2).tolist(),
            "steps_median": float(np.median([r["steps"] for r in records])),
            "steps_max": int(max(r["steps"] for r in records))}


def markdown(rows: list[dict]) -> str:
    joints = [PART_NAMES[j] for j in CONTROLLED]
    lines = ["| measure | condition | success | recovery fired / home | "
             + " | ".join(f"{j} median / worst" for j in joints) + " | periods median / max |",
             "|---|---|---|---|" + "---|" * len(joints) + "---|"]
    for r in rows:
        cells = " | ".join(f"{m:.2f} / {w:.2f}" for m, w in
                           zip(r["median_deg"], r["worst_deg"], strict=True))
        lines.append(f"| {r['measure']} | {r['condition']} | {r['success']}/{r['runs']} | "
                     f"{r['recovery_fired']} / {r['recovery_home']} | {cells} | "
                     f"{r['steps_median']:.0f} / {r['steps_max']} |")
    return "\n".join(lines) + "\n"


def write_own_moves(checkpoint: str, tasks_path: str, out_dir, conditions=("sim", "noisy"),
                    starts=STARTS_DEG, workers: int = 1, overrides: dict | None = None,
                    limits=None, station=None) -> list[dict]:
    """Runs every measure (resumable sweeps under ``out_dir``) and writes the table."""
    out = Path(out_dir) / "own_moves"
    tasks = load_tasks(tasks_path)
    measures = [(f"finisher from +-{e:g} deg", e, False) for e in starts]
    measures.append((f"recovery from w0 {FAR_DEG[0]:g}-{FAR_DEG[1]:g} deg off", FAR_OTHERS_DEG,
                     True))
    rows = []
    for label, spread, far in measures:
        task_set = start_tasks(tasks, spread, far, limits=limits, station=station)
        name = f"{'far' if far else 'pm'}{spread:g}"
        task_file = out / "tasks" / f"{name}.yaml"
        task_file.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(task_file, f"# {label} at the goals of {tasks_path}\n"
                                    + dump_yaml(task_set))
        for condition in conditions:
            config = Path(condition)
            if not config.is_file():
                config = DIAGRAMS_DIR / f"{condition}.yaml"
            servo = {"own_moves.enabled": True, "own_moves.first": True,
                     "own_moves.recover": far, "runtime.precision": "fp32",
                     **(overrides or {})}
            records = sweep.run_sweep([checkpoint], ["gn"], task_file, config,
                                      out / name / config.stem, workers,
                                      servo_overrides=servo)
            rows.append({"measure": label, "condition": config.stem, **_summary(records)})
    write_atomically(Path(out_dir) / "own_moves.json", json.dumps(
        {"checkpoint": checkpoint, "tasks": str(tasks_path), "rows": rows}, indent=1))
    write_atomically(Path(out_dir) / "own_moves.md",
                     f"checkpoint: {checkpoint}; goals of {tasks_path}\n\n" + markdown(rows))
    return rows
