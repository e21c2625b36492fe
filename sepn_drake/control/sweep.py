"""Servo sweeps: every (model, method, task) combination, in parallel processes.

Behind ``scripts/servo_sweep.py``. Writes to ``--out``:
- ``runs/<model>__<method>__<task>.csv``: joint errors (degrees) per iteration;
- ``summary.csv``: one row per run (success, iterations, final per-joint errors, reason);
- ``convergence.png``: mean absolute joint error against iteration, per model and method
  (the paper's Fig. 5/6 analog);
- ``replays/*.html``: Meshcat replays, with ``--replays``;
- ``config.yaml``: the station config used.
"""

import argparse
import csv
import json
import multiprocessing
import time
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load, yaml_load_typed
from pydrake.geometry import StartMeshcat
from tqdm import tqdm

from ..config import DIAGRAMS_DIR, ConfigError, check_document, dump_yaml, load_station_config
from ..sim.baxter_model import NUM_JOINTS
from .tasks import load_tasks

SUMMARY_FIELDS = ["model", "method", "task", "success", "iterations", "stop_reason",
                  "servo_failed", "initial_mean_error_deg", "final_mean_error_deg",
                  "final_joint_error_deg", "control_hz", "wall_s"]


def model_label(spec: str) -> str:
    return spec if spec == "oracle" else Path(spec).stem if spec.endswith(".pt") else spec


def model_labels(models: list[str]) -> list[str]:
    """Labels for the sweep's files and tables: file stems, prefixed with their directory
    where two stems clash (runs/a/best.pt and runs/b/best.pt: a_best, b_best)."""
    labels = [model_label(m) for m in models]
    if len(set(labels)) < len(labels):
        labels = [m if m == "oracle" else f"{Path(m).parent.name}_{Path(m).stem}"
                  for m in models]
    if len(set(labels)) < len(labels):
        raise ValueError(f"models {models} give clashing labels {labels}: pass each once")
    return labels


def run_name(label: str, method: str, task: str) -> str:
    """The file stem of one run's joint-error CSV (runs/) and replay (replays/)."""
    return f"{label}__{method}__{task}"


def load_results(folder: Path) -> list[dict]:
    """A sweep folder read back: per run its model, method, task, success and per-iteration
    joint errors (degrees; the ``joint_errors_deg`` of ``run_task``'s result)."""
    folder = Path(folder)
    summary = folder / "summary.csv"
    if not summary.exists():
        raise FileNotFoundError(f"{summary} not found: pass a folder written by "
                                "scripts/servo_sweep.py")
    results = []
    with open(summary, newline="") as f:
        for row in csv.DictReader(f):
            name = run_name(row["model"], row["method"], row["task"])
            with open(folder / "runs" / f"{name}.csv", newline="") as g:
                errors = [[float(r[f"err_deg_j{j}"]) for j in range(NUM_JOINTS)]
                          for r in csv.DictReader(g)]
            results.append({"model": row["model"], "method": row["method"],
                            "task": row["task"], "success": row["success"] == "True",
                            "joint_errors_deg": np.asarray(errors)})
    return results


def _run_one(job: dict) -> dict:
    from .closed_loop import run_task  # torch: the demo's --station-only imports this module

    config = load_station_config(job["config"])
    task = next(t for t in load_tasks(job["tasks"]) if t.name == job["task"])
    meshcat = None
    if job["replay"]:
        meshcat = StartMeshcat()
    result = run_task(config, job["model"], job["method"], task,
                      servo_overrides=job["servo_overrides"], meshcat=meshcat)
    result["model"] = job["label"]
    out = Path(job["out"])
    name = run_name(job["label"], job["method"], task.name)
    with open(out / "runs" / f"{name}.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["iteration", "pose_error"]
                        + [f"err_deg_j{j}" for j in range(NUM_JOINTS)])
        errors = result["pose_errors"] + [float("nan")]
        for i, row in enumerate(result["joint_errors_deg"]):
            writer.writerow([i, errors[i] if i < len(errors) else float("nan"), *row])
    if meshcat is not None:
        (out / "replays").mkdir(exist_ok=True)
        (out / "replays" / f"{name}.html").write_text(meshcat.StaticHtml())
    return result


def plot_convergence(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[tuple, list] = {}
    for r in results:
        groups.setdefault((r["model"], r["method"]), []).append(r)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (model, method), runs in sorted(groups.items()):
        length = max(len(r["joint_errors_deg"]) for r in runs)
        curves = []
        for r in runs:
            e = np.asarray(r["joint_errors_deg"])[:, r["controlled_joints"]].mean(axis=1)
            curves.append(np.pad(e, (0, length - len(e)), mode="edge"))  # hold the end
        mean = np.mean(curves, axis=0)
        successes = sum(r["success"] for r in runs)
        ax.plot(mean, label=f"{model} {method} ({successes}/{len(runs)})",
                linestyle="-" if method == "gn" else "--")
    ax.set_xlabel("control iteration (30 Hz)")
    ax.set_ylabel("mean absolute joint error (deg)")
    ax.set_yscale("log")
    ax.axhline(1.5, color="grey", lw=0.8, ls=":")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def summary_markdown(results: list[dict]) -> str:
    """One row per (model, method): successes, iterations, final errors (mean over the
    controlled joints, and per joint s0..w2 averaged over tasks; uncontrolled joints in
    parentheses)."""
    lines = ["| model | method | success | mean iterations | final mean error (deg) | "
             "final error per joint s0..w2 (deg) |", "|---|---|---|---|---|---|"]
    groups = {}
    for r in results:
        groups.setdefault((r["model"], r["method"]), []).append(r)
    for (model, method), rs in sorted(groups.items()):
        per_joint = np.mean([r["final_joint_error_deg"] for r in rs], axis=0)
        controlled = set(rs[0]["controlled_joints"])
        joints = " ".join(f"{e:.1f}" if j in controlled else f"({e:.1f})"
                          for j, e in enumerate(per_joint))
        lines.append(
            f"| {model} | {method} | {sum(r['success'] for r in rs)}/{len(rs)} | "
            f"{np.mean([r['iterations'] for r in rs]):.1f} | "
            f"{np.mean([r['final_mean_error_deg'] for r in rs]):.1f} | {joints} |")
    return "\n".join(lines) + "\n"


def parse_overrides(items: list[str]) -> dict:
    """["stop_below=1e-6", "controlled_joints=[0, 1]", ...] -> {"stop_below": 1e-6, ...}:
    ServoConfig fields, each value read as YAML and checked as a config file's would be
    (a ConfigError names the bad key)."""
    from .controller import ServoConfig  # torch: as in _run_one

    lines = []
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--servo {item!r}: expected KEY=VALUE")
        lines.append(f"{key}: {value}")
    if not lines:
        return {}
    data = "\n".join(lines)
    check_document(yaml_load(data=data), ServoConfig, "--servo")
    typed = yaml_load_typed(schema=ServoConfig, data=data, defaults=ServoConfig())
    return {key: getattr(typed, key) for key in yaml_load(data=data)}


def run_sweep(models, methods, tasks_path, config_path, out_dir, workers=1,
              replays=False, task_names=None, servo_overrides=None) -> list[dict]:

    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    config = load_station_config(config_path)
    (out / "config.yaml").write_text(dump_yaml(config))
    (out / "servo_overrides.json").write_text(json.dumps(servo_overrides or {}))
    tasks = load_tasks(tasks_path)
    if task_names:
        tasks = [t for t in tasks if t.name in set(task_names)]
    jobs = [{"model": m, "label": label, "method": method, "task": t.name,
             "tasks": str(tasks_path), "config": str(config_path), "out": str(out),
             "replay": replays, "servo_overrides": servo_overrides or {}}
            for m, label in zip(models, model_labels(models), strict=True)
            for method in methods for t in tasks]
    results = []
    start = time.perf_counter()
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for r in tqdm(pool.imap_unordered(_run_one, jobs), total=len(jobs), desc="servo"):
                results.append(r)
    else:
        for job in tqdm(jobs, desc="servo"):
            results.append(_run_one(job))
    results.sort(key=lambda r: (r["model"], r["method"], r["task"]))
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for r in results:
            writer.writerow({**r, "final_joint_error_deg": " ".join(
                f"{e:.3f}" for e in r["final_joint_error_deg"])})
    plot_convergence(results, out / "convergence.png")
    (out / "summary.md").write_text(summary_markdown(results))
    totals = {}
    for r in results:
        key = f"{r['model']} {r['method']}"
        t = totals.setdefault(key, {"success": 0, "runs": 0, "iterations": []})
        t["success"] += r["success"]
        t["runs"] += 1
        t["iterations"].append(r["iterations"])
    summary = {k: {"success": v["success"], "runs": v["runs"],
                   "mean_iterations": float(np.mean(v["iterations"]))}
               for k, v in totals.items()}
    summary["wall_s"] = time.perf_counter() - start
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return results


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", default=["oracle"],
                        help="'oracle' or checkpoint files (.pt)")
    parser.add_argument("--methods", default="gn,backprop", help="comma-separated: gn,backprop")
    parser.add_argument("--tasks", default=str(DIAGRAMS_DIR / "tasks.yaml"))
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"))
    parser.add_argument("--out", default="outputs/sweep")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--replays", action="store_true", help="write Meshcat HTML replays")
    parser.add_argument("--task-names", nargs="*", help="run only these tasks")
    parser.add_argument("--servo", nargs="*", metavar="KEY=VALUE",
                        help="ServoConfig overrides (YAML values), e.g. stop_below=1e-6 "
                        "monitor_window=0")
    args = parser.parse_args(argv)

    try:
        overrides = parse_overrides(args.servo)
    except ConfigError as e:
        parser.error(str(e))
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    results = run_sweep(args.models, methods, args.tasks, args.config, args.out,
                        args.workers, args.replays, args.task_names, overrides)
    summary = json.loads((Path(args.out) / "summary.json").read_text())
    for key, value in summary.items():
        if key != "wall_s":
            print(f"{key}: {value['success']}/{value['runs']} succeeded, "
                  f"{value['mean_iterations']:.1f} iterations on average")
    print(f"{len(results)} runs in {summary['wall_s']:.1f} s; wrote {args.out}/summary.csv, "
          "summary.md, convergence.png, runs/")
