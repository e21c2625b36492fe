"""Servo sweeps: every (model, method, task) combination, in parallel processes.

Behind ``scripts/servo_sweep.py``. Writes to ``--out``:
- ``runs/<model>__<method>__<task>.csv``: joint errors (degrees) per iteration;
- ``runs/<model>__<method>__<task>.json``: the run's record (``run_task``'s result and the
  settings it ran with), written last: a run with one is finished;
- ``summary.csv``: one row per run (success, iterations, final per-joint errors, reason);
- ``convergence.png``: mean absolute joint error against iteration, per model and method
  (the paper's Fig. 5/6 analog);
- ``summary.md``, ``summary.json``: per model and method, successes and iterations;
- ``replays/*.html``: Meshcat replays, with ``--replays``;
- ``config.yaml``, ``servo_overrides.json``: the station config and ``--servo`` used.

A folder holds one sweep: one station config and one set of ``--servo`` overrides (another
is refused). Every file is written atomically, so after a crash or ``kill -9`` rerunning the
same command keeps the finished runs, redoes only the others, and the summary covers them
all: it is made from every run record in the folder. ``--shard i/n`` (default torchrun's
RANK/WORLD_SIZE) runs every n-th job from i; shards writing into one folder need nothing
more (the last to finish writes the whole summary), and ``--merge DIR ...`` copies the runs
of shard folders written elsewhere into ``--out`` and summarises them.
"""

import argparse
import csv
import dataclasses
import hashlib
import io
import json
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load, yaml_load_typed
from pydrake.geometry import StartMeshcat
from tqdm import tqdm

from ..config import (
    DIAGRAMS_DIR,
    NUM_JOINTS,
    ConfigError,
    check_document,
    dump_yaml,
    load_station_config,
)
from ..data.collection import parse_shard_spec
from ..files import WriteError, save_figure, write_atomically, write_failure
from ..task_set import TaskError, load_tasks


class SweepError(ValueError):
    """A sweep folder cannot be resumed into or merged (other settings, no runs); the
    message names the folder and what to do."""


SUMMARY_FIELDS = ["model", "method", "task", "success", "failure", "success_original",
                  "iterations", "stop_reason",
                  "servo_failed", "initial_mean_error_deg", "final_mean_error_deg",
                  "final_joint_error_deg", "keepout_violations", "compute_ms_mean",
                  "control_hz", "wall_s", "pose_error_stop", "pose_error_probe", "precision",
                  "steps", "own_moves_fired", "own_moves_recovered"]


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


def _errors_csv(result: dict) -> str:
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    writer.writerow(["iteration", "pose_error"] + [f"err_deg_j{j}" for j in range(NUM_JOINTS)])
    errors = result["pose_errors"] + [float("nan")]
    for i, row in enumerate(result["joint_errors_deg"]):
        writer.writerow([i, errors[i] if i < len(errors) else float("nan"), *row])
    return buffer.getvalue()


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
    write_atomically(out / "runs" / f"{name}.csv", _errors_csv(result))
    if meshcat is not None:
        (out / "replays").mkdir(exist_ok=True)
        write_atomically(out / "replays" / f"{name}.html", meshcat.StaticHtml())
    # Last: the record marks the run finished (a kill -9 before it: the run is redone).
    record = {**result, "settings": job["settings"]}
    write_atomically(out / "runs" / f"{name}.json", json.dumps(record))
    return json.loads(json.dumps(record))  # as a kept run reads back (tuples as lists)


# Servo settings that name a file the servo reads (their bytes key a kept run).
FILE_SETTINGS = ("goal_relative.checkpoint",)


def _file_digest(spec: str) -> str | None:
    """sha256 of a checkpoint file (None for 'oracle' and other names): a run is kept only
    for the same weights."""
    path = Path(spec)
    if not path.is_file():
        return None
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _finished(out: Path, job: dict) -> dict | None:
    """The record of ``job``'s run where the folder holds it, finished with the same
    settings (and its replay where one is asked for); else None (to run)."""
    name = run_name(job["label"], job["method"], job["task"])
    path = out / "runs" / f"{name}.json"
    if not path.exists() or (job["replay"] and not (out / "replays" / f"{name}.html").exists()):
        return None
    try:
        record = json.loads(path.read_text())
    except (ValueError, OSError):
        return None
    return record if record.get("settings") == job["settings"] else None


def run_records(folder: Path) -> list[dict]:
    """Every finished run in a sweep folder (its ``runs/*.json``), by model, method, task."""
    records = [json.loads(p.read_text()) for p in sorted((Path(folder) / "runs").glob("*.json"))]
    return sorted(records, key=lambda r: (r["model"], r["method"], r["task"]))


def _sweep_settings(folder: Path) -> tuple[str | None, dict | None]:
    """A folder's station config (the text of its config.yaml) and --servo overrides (by
    dotted key: a folder written before ServoConfig was nested has the flat keys, read
    as their new names)."""
    from ..control.servo_config import canonical_overrides  # torch: as in _run_one

    folder = Path(folder)
    config = folder / "config.yaml"
    overrides = folder / "servo_overrides.json"
    return (config.read_text() if config.exists() else None,
            canonical_overrides(json.loads(overrides.read_text()))
            if overrides.exists() else None)


def _check_settings(folder: Path, config_text: str, overrides: dict, what: str) -> None:
    """Refuses to add runs of other settings to a folder that holds finished runs."""
    folder = Path(folder)
    if not list((folder / "runs").glob("*.json")):
        return
    there_config, there_overrides = _sweep_settings(folder)
    differ = []
    if there_config is not None and there_config != config_text:
        differ.append("station config (config.yaml)")
    if there_overrides is not None and there_overrides != json.loads(json.dumps(overrides)):
        differ.append(f"--servo overrides ({there_overrides} there vs {overrides} here)")
    if differ:
        raise SweepError(f"{folder} holds a servo sweep with another {' and '.join(differ)}: "
                         f"{what} into a new --out folder, or delete {folder} to redo it")


def write_summary(out: Path, wall_s: float = 0.0) -> list[dict]:
    """summary.csv, summary.md, summary.json and convergence.png of every finished run in
    the folder ``out``; returns their records. ``wall_s``: the time the command took."""
    out = Path(out)
    results = run_records(out)
    buffer = io.StringIO(newline="")
    writer = csv.DictWriter(buffer, fieldnames=SUMMARY_FIELDS, extrasaction="ignore")
    writer.writeheader()
    for r in results:
        writer.writerow({**r, "final_joint_error_deg": " ".join(
            f"{e:.3f}" for e in r["final_joint_error_deg"]),
            # what the learned net ran in (the record's precision says how it was chosen)
            "precision": (r.get("precision") or {}).get("used", "")})
    # unique: shards writing into one folder write the summary at once
    write_atomically(out / "summary.csv", buffer.getvalue(), unique=True)
    plot_convergence(results, out / "convergence.png")
    write_atomically(out / "summary.md", summary_markdown(results), unique=True)
    totals = {}
    for r in results:
        key = f"{r['model']} {r['method']}"
        t = totals.setdefault(key, {"success": 0, "runs": 0, "iterations": [],
                                    "violating_runs": 0, "records": []})
        t["success"] += r["success"]
        t["runs"] += 1
        t["iterations"].append(r["iterations"])
        # Records of runs made before keep-out boxes and step timing were recorded lack them.
        t["violating_runs"] += r.get("keepout_violations", 0) > 0
        t["records"].append(r)
    summary = {k: {"success": v["success"], "runs": v["runs"],
                   "mean_iterations": float(np.mean(v["iterations"])),
                   "violating_runs": v["violating_runs"],
                   "mean_compute_ms": mean_compute_ms(v["records"]),
                   "success_original": sum(r.get("success_original", False)
                                           for r in v["records"]),
                   "failures": failure_counts(v["records"]),
                   "own_moves": own_moves_counts(v["records"]),
                   "time_to_success": time_to_success(v["records"])}
               for k, v in totals.items()}
    summary["wall_s"] = wall_s
    write_atomically(out / "summary.json", json.dumps(summary, indent=1), unique=True)
    return results


def plot_convergence(results: list[dict], path: Path, title: str | None = None) -> None:
    """Mean absolute joint error against iteration, a curve per model and method (the
    legend names each by its ``model`` label); ``title`` above it, where given. Written
    atomically (with a temporary file of this process's own: sweep shards share a folder)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = convergence_figure(results, title)
    save_figure(fig, path, unique=True)
    plt.close(fig)


def convergence_figure(results: list[dict], title: str | None = None):
    """``plot_convergence``'s figure, not saved."""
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
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def summary_markdown(results: list[dict]) -> str:
    """One row per (model, method): successes, iterations, final errors (mean over the
    controlled joints, and per joint s0..w2 averaged over tasks; uncontrolled joints in
    parentheses)."""
    lines = ["| model | method | success | original test | failures: near miss / blind / "
             "stopped early | mean iterations | final mean error (deg) | "
             "final error per joint s0..w2 (deg) | runs into a keep-out box | "
             "step compute (ms) | finisher fired / home; recovery fired / home | "
             "time to success, median / worst (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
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
            f"{_count_original(rs)} | {_failure_counts(rs)} | "
            f"{np.mean([r['iterations'] for r in rs]):.1f} | "
            f"{np.mean([r['final_mean_error_deg'] for r in rs]):.1f} | {joints} | "
            f"{sum(r.get('keepout_violations', 0) > 0 for r in rs)} | "
            f"{_format_ms(mean_compute_ms(rs))} | {own_moves_text(own_moves_counts(rs))} | "
            f"{time_text(time_to_success(rs))} |")
    return "\n".join(lines) + "\n"


def own_moves_counts(records) -> dict:
    """How often the finisher (own_moves) took over and how often that run ended a success;
    the same for its far-stall recovery."""
    fired = [r for r in records if r.get("own_moves_fired")]
    recovered = [r for r in fired if r.get("own_moves_recovered")]
    return {"fired": len(fired), "home": sum(r["success"] for r in fired),
            "recovery_fired": len(recovered), "recovery_home": sum(r["success"] for r in recovered)}


def time_to_success(records) -> dict:
    """The successes' controller periods (all of them, the finisher's included): median and
    worst, in periods and simulated seconds. Records from before periods were counted
    have none."""
    done = [r for r in records if r["success"] and "steps" in r]
    if not done:
        return {"runs": 0}
    steps = np.array([r["steps"] for r in done])
    seconds = np.array([r["sim_time_s"] for r in done])
    return {"runs": len(done), "median_steps": float(np.median(steps)),
            "max_steps": int(steps.max()), "median_s": float(np.median(seconds)),
            "max_s": float(seconds.max())}


def own_moves_text(counts: dict | None) -> str:
    """An ``own_moves_counts`` as a table cell: "fired / home; recovery fired / home"."""
    if not counts:
        return "-"
    return (f"{counts['fired']} / {counts['home']}; "
            f"{counts['recovery_fired']} / {counts['recovery_home']}")


def time_text(t: dict | None) -> str:
    """A ``time_to_success`` as a table cell: "median / worst" seconds, "-" for none."""
    return f"{t['median_s']:.1f} / {t['max_s']:.1f}" if t and t.get("runs") else "-"


def failure_counts(records) -> dict:
    """{"near miss": n, "blind": n, "stopped early": n, "keep-out": n} over the records'
    ``failure`` classes (servo_record.failure_class; blind of any joint counted together)."""
    counts = {"near miss": 0, "blind": 0, "stopped early": 0, "keep-out": 0}
    for r in records:
        kind = r.get("failure", "")
        if kind:
            counts["blind" if kind.startswith("blind") else kind] += 1
    return counts


def blind_joints(records) -> list[str]:
    """The joints the records' blind failures name ("blind (w0)" -> "w0"), sorted."""
    return sorted({r["failure"][7:-1] for r in records
                   if r.get("failure", "").startswith("blind")})


def _failure_counts(records) -> str:
    if any("failure" not in r for r in records):  # runs recorded before the classes
        return "n/a"
    c = failure_counts(records)
    blind = blind_joints(records)
    text = f"{c['near miss']} / {c['blind']}{' (' + ', '.join(blind) + ')' if blind else ''}" \
        f" / {c['stopped early']}"
    return text + (f" (+{c['keep-out']} keep-out)" if c["keep-out"] else "")


def _count_original(records) -> str:
    if any("success_original" not in r for r in records):
        return "n/a"
    return f"{sum(r['success_original'] for r in records)}/{len(records)}"


def mean_compute_ms(records) -> float:
    """The runs' mean step compute time; NaN where no record has one (records made before
    it was kept)."""
    ms = [r["compute_ms_mean"] for r in records
          if np.isfinite(r.get("compute_ms_mean", float("nan")))]
    return float(np.mean(ms)) if ms else float("nan")


def _format_ms(ms: float) -> str:
    return f"{ms:.1f}" if np.isfinite(ms) else "n/a"


def parse_overrides(items: list[str]) -> dict:
    """["stop.below=1e-6", "controlled_joints=[0, 1]", ...] -> {"stop.below": 1e-6, ...}:
    ServoConfig settings by dotted key (``servo_config.setting_keys``), each value read as
    YAML and checked as a config file's would be (a ConfigError names the bad key, and
    the valid ones for a key that is not a setting)."""
    # Imported here, as in _run_one: the servo config imports torch.
    from ..control.servo_config import ServoConfig, check_keys, nested, setting

    lines = []
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--servo {item!r}: expected KEY=VALUE")
        lines.append((key.strip(), value))
    if not lines:
        return {}
    check_keys([key for key, _ in lines])
    data = _yaml_document(nested(dict(lines)))  # the values' text as a config file has it
    check_document(yaml_load(data=data), ServoConfig, "--servo")
    typed = yaml_load_typed(schema=ServoConfig, data=data, defaults=ServoConfig())
    try:  # a value of the right type may still be no valid setting: say so before any run
        typed.validate()
    except ValueError as e:
        raise ConfigError(f"--servo {' '.join(items)}: {e}") from None
    return {key: setting(typed, key) for key, _ in lines}


def _yaml_document(tree: dict, indent: str = "") -> str:
    """{"monitor": {"window": "10"}} -> "monitor:\n  window: 10\n" (values as written)."""
    return "".join(f"{indent}{k}:\n{_yaml_document(v, indent + '  ')}" if isinstance(v, dict)
                   else f"{indent}{k}: {v}\n" for k, v in tree.items())


def _task_settings(task) -> dict:
    """A task as a run's settings record it; a task without keep-out boxes as before they
    existed, so that older sweep folders resume."""
    settings = dataclasses.asdict(task)
    if not settings["keepout"]:
        del settings["keepout"]
    return settings


def run_sweep(models, methods, tasks_path, config_path, out_dir, workers=1,
              replays=False, task_names=None, servo_overrides=None,
              shard: tuple[int, int] = (0, 1)) -> list[dict]:
    """Runs this shard's jobs (every (model, method, task), every n-th from i for ``shard``
    = (i, n)) that ``out_dir`` does not hold finished, then writes the summary of every run
    in the folder and returns their records."""
    tasks = load_tasks(tasks_path)
    known = [t.name for t in tasks]
    unknown = [n for n in task_names or [] if n not in known]
    if unknown:  # before anything is written
        raise SweepError(f"--task-names {' '.join(unknown)}: not in {tasks_path}, whose tasks "
                         f"are {' '.join(known)}")
    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    config = load_station_config(config_path)
    config_text = dump_yaml(config)
    overrides = servo_overrides or {}
    _check_settings(out, config_text, overrides, "run it")
    write_atomically(out / "config.yaml", config_text, unique=True)
    write_atomically(out / "servo_overrides.json", json.dumps(overrides), unique=True)
    if task_names:
        tasks = [t for t in tasks if t.name in set(task_names)]
    digests = {m: _file_digest(m) for m in models}
    # Files the servo reads beside the model (the goal-relative estimator): a run is kept
    # only for the same bytes. Absent where none is named, as in folders written before.
    named = {key: _file_digest(str(overrides[key])) for key in FILE_SETTINGS
             if overrides.get(key)}
    jobs = [{"model": m, "label": label, "method": method, "task": t.name,
             "tasks": str(tasks_path), "config": str(config_path), "out": str(out),
             "replay": replays, "servo_overrides": overrides,
             # What a finished run must have run with to be kept.
             "settings": json.loads(json.dumps({
                 "model": m, "model_sha256": digests[m], "method": method,
                 "task": _task_settings(t),
                 **({"files_sha256": named} if named else {})}))}
            for m, label in zip(models, model_labels(models), strict=True)
            for method in methods for t in tasks]
    i, n = shard
    jobs = jobs[i::n]
    todo = [job for job in jobs if _finished(out, job) is None]
    if len(todo) < len(jobs):
        print(f"{out}: {len(jobs) - len(todo)} of {len(jobs)} runs already finished, kept")
    start = time.perf_counter()
    if workers > 1 and len(todo) > 1:
        from .closed_loop import settle_precision  # torch, as run_task

        for model in models:  # one precision choice for every worker's runs
            for method in methods:
                settle_precision(config, model, method, overrides)
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for _ in tqdm(pool.imap_unordered(_run_one, todo), total=len(todo), desc="servo"):
                pass
    else:
        for job in tqdm(todo, desc="servo"):
            _run_one(job)
    return write_summary(out, time.perf_counter() - start)


def merge_sweeps(folders, out_dir) -> list[dict]:
    """Copies the finished runs of the sweep ``folders`` (shards of one sweep, say) into
    ``out_dir`` and writes the summary of every run there; returns their records. The
    folders must hold runs of one station config and one set of --servo overrides."""
    out = Path(out_dir)
    start = time.perf_counter()
    first = None
    for folder in map(Path, folders):
        if not list((folder / "runs").glob("*.json")):
            raise SweepError(f"{folder} holds no finished servo runs (runs/*.json): pass "
                             "folders written by scripts/servo_sweep.py")
        settings = _sweep_settings(folder)
        if first is None:
            first = settings
            (out / "runs").mkdir(parents=True, exist_ok=True)
            _check_settings(out, *first, "merge them")
        elif settings != first:
            raise SweepError(f"{folder} holds a servo sweep with another station config or "
                             f"--servo overrides than {folders[0]}: they cannot be merged")
    for folder in map(Path, folders):
        for record in sorted((folder / "runs").glob("*.json")):
            name = record.stem
            pairs = [(folder / "runs" / f"{name}.csv", out / "runs" / f"{name}.csv"),
                     (folder / "replays" / f"{name}.html", out / "replays" / f"{name}.html"),
                     (record, out / "runs" / f"{name}.json")]  # the record last
            for src, dst in pairs:
                if src.exists() and not (dst.exists() and src.samefile(dst)):
                    dst.parent.mkdir(exist_ok=True)
                    write_atomically(dst, src.read_bytes())
    config_text, overrides = first
    if config_text is not None:
        write_atomically(out / "config.yaml", config_text, unique=True)
    write_atomically(out / "servo_overrides.json", json.dumps(overrides or {}))
    return write_summary(out, time.perf_counter() - start)


def main(argv=None) -> None:
    """The sweep's command line (``scripts/servo_sweep.py``): a bad checkpoint, station
    config, task file or sweep folder, or a failed write (a full disk), ends it with one
    line that names it."""
    from ..learning.checkpoints import CheckpointError  # torch: as in _run_one

    try:
        _main(argv)
    except WriteError as e:
        sys.exit("servo_sweep.py: error: " + write_failure(
            e, "every finished run (runs/*.json) is kept",
            "to resume: the finished runs are not servoed again"))
    except (CheckpointError, ConfigError, SweepError, TaskError, FileNotFoundError) as e:
        sys.exit(f"servo_sweep.py: error: {e}")


def _main(argv) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+", default=["oracle"],
                        help="'oracle' or checkpoint files (.pt)")
    parser.add_argument("--methods", default="gn,backprop",
                        help="comma-separated: gn,backprop,mpc")
    parser.add_argument("--tasks", default=str(DIAGRAMS_DIR / "tasks.yaml"))
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"))
    parser.add_argument("--out", default="outputs/sweep")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--replays", action="store_true", help="write Meshcat HTML replays")
    parser.add_argument("--task-names", nargs="*", help="run only these tasks")
    parser.add_argument("--servo", nargs="*", metavar="KEY=VALUE",
                        help="ServoConfig settings by dotted key (YAML values), e.g. "
                        "stop.below=1e-6 monitor.window=0 mpc.planner=ilqr")
    parser.add_argument("--shard", default=None,
                        help="i/n: run every n-th job from i (default RANK/WORLD_SIZE from "
                             "torchrun, else 0/1)")
    parser.add_argument("--merge", nargs="+", metavar="DIR",
                        help="run nothing: copy the finished runs of these sweep folders "
                             "(shards run elsewhere) into --out and summarise them all")
    args = parser.parse_args(argv)

    if args.merge:
        results = merge_sweeps(args.merge, args.out)
    else:
        from ..control.servo_config import METHODS  # torch: as in _run_one

        try:
            overrides = parse_overrides(args.servo)
            shard = parse_shard_spec(args.shard)
        except (ConfigError, ValueError) as e:
            parser.error(str(e))
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        unknown = [m for m in methods if m not in METHODS]
        if unknown or not methods:
            what = (f"{', '.join(map(repr, unknown))} is not a method" if unknown
                    else f"{args.methods!r} names no method")
            parser.error(f"argument --methods: {what} (choose from {', '.join(METHODS)}, "
                         "comma-separated)")
        results = run_sweep(args.models, methods, args.tasks, args.config, args.out,
                            args.workers, args.replays, args.task_names, overrides, shard)
    summary = json.loads((Path(args.out) / "summary.json").read_text())
    for key, value in summary.items():
        if key != "wall_s":
            print(f"{key}: {value['success']}/{value['runs']} succeeded, "
                  f"{value['mean_iterations']:.1f} iterations on average, "
                  f"{value['violating_runs']} entered a keep-out box, "
                  f"{value['mean_compute_ms']:.1f} ms a step")
    print(f"{len(results)} runs in {args.out} ({summary['wall_s']:.1f} s); wrote "
          f"{args.out}/summary.csv, summary.md, convergence.png, runs/")
