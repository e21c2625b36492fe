"""Fast smoke runs of the station's command-line scripts, in subprocesses."""

import json
import os
import subprocess
import sys

from sepn_drake.config import REPO_ROOT

ENV = {**os.environ, "MPLBACKEND": "Agg"}


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, *args], cwd=REPO_ROOT, env=ENV, timeout=timeout,
                          capture_output=True, text=True, check=True)


def test_build_and_sim_writes_its_outputs(tmp_path):
    _run("scripts/build_and_sim.py", "--station-only", "--out", str(tmp_path),
         "--duration", "0.5")
    for name in ("frames.png", "diagram.dot", "replay.html", "summary.json", "config.yaml"):
        assert (tmp_path / name).stat().st_size > 0, name
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["arm_pixel_share"] > 0.05
    assert summary["mean_arm_flow_cm"] > 0.0  # the scripted motion moves the arm
    assert summary["visible_arm_fraction"] > 0.8
    assert "<html" in (tmp_path / "replay.html").read_text()[:2000].lower()


def test_main_job_servos_task0(tmp_path):
    _run("scripts/build_and_sim.py", "--out", str(tmp_path))
    result = json.loads((tmp_path / "result.json").read_text())
    assert set(result) >= {"task", "model", "method", "success", "iterations",
                           "final_joint_error_deg", "control_hz"}
    assert len(result["final_joint_error_deg"]) == 7
    assert result["task"] == "task0" and result["method"] == "gn"
    assert result["success"], result  # the shipped +JA model servos task 0
    for name in ("convergence.png", "replay.html", "diagram.dot"):
        assert (tmp_path / name).stat().st_size > 0


def test_benchmark_quick_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    _run("scripts/benchmark.py", "--quick", "--only", "render_fps_60x80", "station_fps_60x80",
         "--json", str(out))
    results = json.loads(out.read_text())
    assert results["results"]["render_fps_60x80"] > 0
    assert "station_overhead_60x80" in results["results"]
    assert results["machine"]["cores"] >= 1
    from sepn_drake.learning.models import cpu_info

    assert results["machine"]["cpu"] == cpu_info()[0]  # every JSON names the CPU
    assert results["rows"]["render_fps_60x80"]["precision"] == "-"


def test_benchmark_rows_say_their_precision_and_skip_emulated_bf16(monkeypatch):
    from sepn_drake.benchmarks.run import benchmarks
    from sepn_drake.learning import models

    monkeypatch.setattr(models, "bf16_is_fast", lambda: False)  # a CPU without bf16 units
    table = benchmarks(quick=True)
    bf16 = [name for name, row in table.items() if row.precision == "bf16"]
    assert "control_hz_sepn_wide_240x320_bf16" in bf16
    assert "train_step_ms_sepn_wide_240x320_b16_bf16_channels_last" in bf16
    for name in bf16:
        assert table[name].skip and "bf16" in table[name].skip, name
    for name, row in table.items():
        assert row.precision in ("-", "fp32", "bf16", "int8", "auto"), name
        if row.precision == "fp32" and row.runtime == "eager":
            assert row.skip is None, name
    monkeypatch.setattr(models, "bf16_is_fast", lambda: True)
    assert benchmarks(quick=True)["control_hz_sepn_wide_240x320_bf16"].skip is None


def test_servo_sweep_smoke(tmp_path):
    _run("scripts/servo_sweep.py", "--models", "oracle", "--methods", "gn,backprop",
         "--task-names", "task0", "--out", str(tmp_path), "--workers", "2")
    import csv

    rows = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert {(r["model"], r["method"]) for r in rows} == {("oracle", "gn"), ("oracle", "backprop")}
    assert all(r["success"] == "True" for r in rows)
    assert (tmp_path / "convergence.png").stat().st_size > 0
    assert len(list((tmp_path / "runs").glob("*.csv"))) == 2
    table = (tmp_path / "summary.md").read_text()
    assert "| oracle | gn | 1/1 |" in table and "| oracle | backprop | 1/1 |" in table
    # The sweep folder feeds the combined convergence figure; a folder without a sweep
    # is refused by name.
    out = _run("scripts/convergence_figure.py", str(tmp_path), "--out",
               str(tmp_path / "fig.png")).stdout
    assert "(2 runs)" in out and (tmp_path / "fig.png").stat().st_size > 0
    bad = subprocess.run([sys.executable, "scripts/convergence_figure.py", str(tmp_path / "runs"),
                          "--out", str(tmp_path / "x.png")], cwd=REPO_ROOT, env=ENV,
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "summary.csv not found" in bad.stderr


def test_gpu_benchmark_runs_on_the_cpu(tmp_path):
    out = tmp_path / "gpu.json"
    _run("scripts/gpu_benchmark.py", "--device", "cpu", "--steps", "1", "--height", "60",
         "--width", "80", "--channels", "narrow", "--json", str(out))
    result = json.loads(out.read_text())
    assert result["device"] == "cpu"
    assert result["train_step_ms_sepn_narrow_60x80_b16_fp32"] > 0
    assert result["control_hz_sepn_narrow_60x80_bf16"] > 0
