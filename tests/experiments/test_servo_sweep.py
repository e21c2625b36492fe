"""Servo sweeps resume after a crash, split into shards and merge (scripts/servo_sweep.py).

The fast tests replace ``run_task`` by a stand-in that servos nothing (the sweep's own
bookkeeping is what they test); ``test_a_killed_sweep_resumes`` is the real thing, a
``kill -9`` of the script mid-sweep."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scripts_in_process import run_script
from small_disk import error_line

from sepn_drake.config import REPO_ROOT
from sepn_drake.experiments import closed_loop, sweep

JOBS = {(method, task) for method in ("gn", "backprop") for task in ("task0", "task1")}
ARGS = ["--models", "oracle", "--methods", "gn,backprop", "--task-names", "task0", "task1"]


class FakeRuns:
    """Stands in for ``closed_loop.run_task``: a record of the shape it returns, and the
    jobs it was called for; ``crash_after`` calls, it raises (a crash mid-sweep)."""

    def __init__(self, crash_after=None):
        self.calls, self.crash_after = [], crash_after

    def __call__(self, config, model, method, task, servo_overrides=None, meshcat=None):
        if self.crash_after is not None and len(self.calls) >= self.crash_after:
            raise RuntimeError("crash")
        self.calls.append((method, task.name))
        errors = np.linspace(10.0, 1.0, 4)[:, None] * np.ones(7)
        return {"task": task.name, "model": model, "method": method, "success": True,
                "iterations": 3, "stop_reason": "converged", "servo_failed": False,
                "final_joint_error_deg": errors[-1].tolist(), "initial_mean_error_deg": 10.0,
                "final_mean_error_deg": 1.0, "pose_errors": [0.3, 0.2, 0.1],
                "joint_errors_deg": errors.tolist(), "controlled_joints": list(range(7)),
                "control_hz": 30.0, "wall_s": 0.1}


@pytest.fixture
def fake_runs(monkeypatch):
    def install(crash_after=None):
        runs = FakeRuns(crash_after)
        monkeypatch.setattr(closed_loop, "run_task", runs)
        return runs

    monkeypatch.delenv("RANK", raising=False)
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    return install


def _summary(folder):
    with open(folder / "summary.csv", newline="") as f:
        return {(r["method"], r["task"]) for r in csv.DictReader(f)}


def test_a_crashed_sweep_resumes_keeping_its_finished_runs(fake_runs, tmp_path):
    out = tmp_path / "sweep"
    crashing = fake_runs(crash_after=2)
    with pytest.raises(RuntimeError, match="crash"):
        sweep.main([*ARGS, "--out", str(out)])
    done = sorted(p.name for p in (out / "runs").glob("*.json"))
    assert len(done) == 2 and len(crashing.calls) == 2
    assert not list((out / "runs").glob("*.tmp"))  # each record written atomically
    kept = {p: p.read_bytes() for p in (out / "runs").glob("*")}

    resumed = fake_runs()
    sweep.main([*ARGS, "--out", str(out)])  # the same command again
    assert set(resumed.calls) == JOBS - set(crashing.calls)  # only what was left
    assert all(p.read_bytes() == data for p, data in kept.items())
    assert _summary(out) == JOBS  # the summary covers every run
    assert (out / "convergence.png").stat().st_size > 0
    assert "| oracle | gn | 2/2 |" in (out / "summary.md").read_text()

    again = fake_runs()
    sweep.main([*ARGS, "--out", str(out)])
    assert again.calls == []  # all finished: nothing redone

    # A run recorded with other settings (here: another task definition) is redone...
    record = out / "runs" / "oracle__gn__task1.json"
    data = json.loads(record.read_text())
    data["settings"]["task"]["goal"][0] += 0.1
    record.write_text(json.dumps(data))
    redo = fake_runs()
    sweep.main([*ARGS, "--out", str(out)])
    assert redo.calls == [("gn", "task1")]
    # ... and other --servo overrides are refused by name, for the whole folder: one line.
    with pytest.raises(SystemExit, match=r"error: .*another --servo overrides .*new --out"):
        sweep.main([*ARGS, "--out", str(out), "--servo", "stop.max_steps=5"])


def test_shards_split_the_jobs_and_merge_into_one_summary(fake_runs, monkeypatch, tmp_path):
    first = fake_runs()
    sweep.main([*ARGS, "--out", str(tmp_path / "a"), "--shard", "0/2"])
    monkeypatch.setenv("RANK", "1")  # the default: torchrun's rank and world size
    monkeypatch.setenv("WORLD_SIZE", "2")
    second = fake_runs()
    sweep.main([*ARGS, "--out", str(tmp_path / "b")])
    assert len(first.calls) == len(second.calls) == 2
    assert set(first.calls) | set(second.calls) == JOBS
    assert not set(first.calls) & set(second.calls)
    assert _summary(tmp_path / "a") == set(first.calls)

    merged = fake_runs()  # one command merges the shard folders; it servos nothing
    sweep.main(["--out", str(tmp_path / "all"), "--merge", str(tmp_path / "a"),
                str(tmp_path / "b")])
    assert merged.calls == []
    assert _summary(tmp_path / "all") == JOBS
    assert len(list((tmp_path / "all" / "runs").glob("*.csv"))) == 4
    summary = json.loads((tmp_path / "all" / "summary.json").read_text())
    assert summary["oracle gn"]["runs"] == summary["oracle backprop"]["runs"] == 2
    assert (tmp_path / "all" / "convergence.png").stat().st_size > 0
    assert sweep.load_results(tmp_path / "all")[0]["joint_errors_deg"].shape == (4, 7)

    # Shards sharing one folder: the last to finish summarises them all.
    monkeypatch.delenv("RANK")
    monkeypatch.delenv("WORLD_SIZE")
    for i in (0, 1):
        sweep.main([*ARGS, "--out", str(tmp_path / "shared"), "--shard", f"{i}/2"])
    assert _summary(tmp_path / "shared") == JOBS

    # Folders of other settings do not merge; a folder without runs is named.
    sweep.main([*ARGS, "--out", str(tmp_path / "other"), "--servo", "stop.max_steps=5"])
    with pytest.raises(SystemExit, match="error: .*cannot be merged"):
        sweep.main(["--out", str(tmp_path / "x"), "--merge", str(tmp_path / "a"),
                    str(tmp_path / "other")])
    with pytest.raises(SystemExit, match="error: .*holds no finished servo runs"):
        sweep.main(["--out", str(tmp_path / "x"), "--merge", str(tmp_path / "empty")])


@pytest.mark.parametrize("pages,fails_at", [
    (0, "config.yaml"),  # before anything is servoed
    (1, "runs/oracle__gn__task1.json"),  # the run's CSV fits, its record does not
    (3, "convergence.png"),  # every run finished, the summary.csv written, then its figure
])
def test_a_full_disk_ends_in_one_line_and_the_rerun_resumes(fake_runs, small_disk, pages,
                                                            fails_at):
    """A disk that fills for real (a tmpfs, tests/small_disk.py) with ``pages`` pages left
    once task0 is finished: the sweep of task0 and task1 ends in one line naming the file,
    nothing half-written is left, the finished run is kept byte for byte, and after space
    is freed the same command servos only what was left."""
    out = small_disk.path / "sweep"
    args = ["--models", "oracle", "--methods", "gn", "--task-names", "task0", "task1",
            "--out", out]
    fake_runs()
    assert run_script("servo_sweep.py", *args[:-3], "--out", out).returncode == 0
    finished = {p: p.read_bytes() for p in (out / "runs").glob("*")}
    small_disk.fill(leave=pages * 4096)
    full = run_script("servo_sweep.py", *args)
    assert error_line(full) == (
        f"servo_sweep.py: error: Writing {out / fails_at} failed ([Errno 28] No space left on "
        f"device): nothing partial is left and {Path(fails_at).name} "
        + ("still holds what it held before" if (out / fails_at).exists() else "was not written")
        + "; every finished run (runs/*.json) is kept. The disk is full: free space and rerun "
        "the same command to resume: the finished runs are not servoed again.")
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]
    assert all(p.read_bytes() == data for p, data in finished.items())
    assert (out / "convergence.png").read_bytes()[:4] == b"\x89PNG"

    small_disk.free()
    rerun = fake_runs()
    assert run_script("servo_sweep.py", *args).returncode == 0
    assert rerun.calls == ([] if fails_at == "convergence.png" else [("gn", "task1")])
    assert _summary(out) == {("gn", "task0"), ("gn", "task1")}


@pytest.mark.parametrize("spec", ["2/2", "one", "0/0"])
def test_a_bad_shard_is_named(fake_runs, tmp_path, spec, capsys):
    fake_runs()
    with pytest.raises(SystemExit):
        sweep.main([*ARGS, "--out", str(tmp_path), "--shard", spec])
    assert "--shard" in capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.slow
def test_a_killed_sweep_resumes(tmp_path):
    """A real ``kill -9`` of the script once its first run is recorded; the same command
    then keeps that run (byte for byte), servos the rest, and summarises all four."""
    out = tmp_path / "sweep"
    command = [sys.executable, "scripts/servo_sweep.py", *ARGS, "--out", str(out),
               "--workers", "1"]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.Popen(command, cwd=REPO_ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not list((out / "runs").glob("*.json")):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    finished = {p: p.read_bytes() for p in (out / "runs").glob("*.json")}
    assert 1 <= len(finished) < len(JOBS) and not (out / "summary.csv").exists()
    rerun = subprocess.run(command, cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                           timeout=600, check=True)
    assert f"{len(finished)} of 4 runs already finished, kept" in rerun.stdout
    assert all(p.read_bytes() == data for p, data in finished.items())
    assert _summary(out) == JOBS


def test_an_unknown_task_name_is_an_error_naming_the_known_ones(fake_runs, tmp_path):
    runs = fake_runs()
    out = tmp_path / "sweep"
    with pytest.raises(SystemExit, match=r"error: --task-names task99: not in .*tasks\.yaml, "
                       r"whose tasks are task0 task1 .* task10"):
        sweep.main(["--models", "oracle", "--methods", "gn", "--task-names", "task0",
                    "task99", "--out", str(out)])
    assert not runs.calls and not out.exists()  # nothing ran, nothing was written


def test_servo_overrides_by_dotted_key_and_an_old_folders_flat_keys(fake_runs, tmp_path):
    """--servo names nested settings by dotted key; a key that is not one is refused with
    the valid keys (a renamed one with its new name); a folder written with the flat
    config's keys resumes under their new names."""
    assert sweep.parse_overrides(["monitor.window=0", "mpc.planner=ilqr", "u_max=0.5"]) \
        == {"monitor.window": 0, "mpc.planner": "ilqr", "u_max": 0.5}
    with pytest.raises(sweep.ConfigError, match=r"monitor\.windw: not a servo setting; "
                       r"the settings are method, .*monitor\.window"):
        sweep.parse_overrides(["monitor.windw=0"])
    with pytest.raises(sweep.ConfigError, match=r"max_steps: the servo setting is now "
                       r"stop\.max_steps"):
        sweep.parse_overrides(["max_steps=5"])
    with pytest.raises(sweep.ConfigError, match="monitor.window must be an integer"):
        sweep.parse_overrides(["monitor.window=ten"])
    # A value of the right type that is no valid setting: named before anything runs.
    with pytest.raises(sweep.ConfigError, match=r"--servo mpc\.planner=foo: .*'mppi' or 'ilqr'"):
        sweep.parse_overrides(["mpc.planner=foo"])
    # The sensor-levers study's pose filter and multi-frame goal, removed in issue 28.
    for removed in ("pose_filter=true", "pose_filter_gain=0.3", "goal_frames=5"):
        key = removed.partition("=")[0]
        with pytest.raises(sweep.ConfigError, match=rf"--servo {key}: not a servo setting; "
                           r"the settings are method, .*monitor\.window"):
            sweep.parse_overrides([removed])

    out = tmp_path / "old"
    first = fake_runs()
    sweep.main([*ARGS, "--out", str(out), "--servo", "stop.max_steps=5", "monitor.window=0"])
    assert len(first.calls) == 4
    # The folder as the flat config wrote it: the same settings under their old keys.
    (out / "servo_overrides.json").write_text(json.dumps({"max_steps": 5,
                                                          "monitor_window": 0}))
    again = fake_runs()
    sweep.main([*ARGS, "--out", str(out), "--servo", "monitor.window=0", "stop.max_steps=5"])
    assert again.calls == []  # every run kept
    assert json.loads((out / "servo_overrides.json").read_text()) == \
        {"monitor.window": 0, "stop.max_steps": 5}
