"""Fast smoke runs of the station's command-line scripts (in this process:
``scripts_in_process``; the slow main-job check runs a real one)."""

import csv
import json
import math
import os
import subprocess
import sys

import pytest
from scripts_in_process import run_script
from small_disk import error_line

from sepn_drake.benchmarks import run as benchmark_run
from sepn_drake.config import REPO_ROOT
from sepn_drake.control.runtimes import RUNTIMES, available
from sepn_drake.learning import precision as precision_policy

ENV = {**os.environ, "MPLBACKEND": "Agg"}


def _run(script, *args):
    return run_script(script.removeprefix("scripts/"), *args, env={"MPLBACKEND": "Agg"},
                      check=True)


def _run_process(*args, timeout=600):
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


def test_build_and_sim_help_opens_with_a_sentence_for_a_user():
    """Its --help says, after argparse's usage, what it does and writes, in words (not
    the module's docstring, whose reST double backquotes are for the code's readers)."""
    help_text = _run("scripts/build_and_sim.py", "--help").stdout
    description = help_text.split("\n\n")[1]  # the paragraph after the usage
    first = description.splitlines()[0]
    assert first.startswith("Servos one task") and "`" not in description
    for name in ("result.json", "convergence.png", "replay.html", "--station-only"):
        assert name in " ".join(description.split()), name


def test_convergence_figure_names_the_model_and_the_task():
    """The main job's figure: the legend names the model by its short name (the
    checkpoint's stem, never its path), the title the task and its file."""
    import numpy as np

    from sepn_drake.config import DIAGRAMS_DIR, MODELS_DIR
    from sepn_drake.experiments.demo import task_title
    from sepn_drake.experiments.sweep import convergence_figure, model_label

    checkpoint = str(MODELS_DIR / "checkpoints" / "sepn_ja_cpu_60x80.pt")
    title = task_title(0, "task0", DIAGRAMS_DIR / "tasks.yaml")
    assert title == "task 0 (diagrams/tasks.yaml)"
    assert task_title(2, "reach", "/elsewhere/my_tasks.yaml") == \
        "task 2 (/elsewhere/my_tasks.yaml): reach"
    errors = np.linspace(30.0, 1.0, 5)[:, None] * np.ones(7)
    result = {"model": model_label(checkpoint), "method": "gn", "success": True,
              "joint_errors_deg": errors, "controlled_joints": list(range(7))}
    figure = convergence_figure([result], title)
    ax = figure.axes[0]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["sepn_ja_cpu_60x80 gn (1/1)"]
    assert ax.get_title() == "task 0 (diagrams/tasks.yaml)"
    assert model_label("oracle") == "oracle"
    import matplotlib.pyplot as plt

    plt.close(figure)


@pytest.mark.slow
def test_main_job_servos_task0(tmp_path):
    """The whole main job; test_servo_checkpoint's test_shipped_checkpoint_servos_toward_the_goal
    is its fast form."""
    _run_process("scripts/build_and_sim.py", "--out", str(tmp_path))
    result = json.loads((tmp_path / "result.json").read_text())
    assert set(result) >= {"task", "model", "method", "success", "iterations",
                           "final_joint_error_deg", "control_hz"}
    assert len(result["final_joint_error_deg"]) == 7
    assert result["task"] == "task0" and result["method"] == "gn"
    assert result["success"], result  # the shipped +JA model servos task 0
    assert result["model"] == "sepn_ja_cpu_60x80"  # its short name, not the path
    # What the encoder ran in, and how that was decided (a rule or a measurement).
    assert result["precision"]["requested"] == "auto"
    assert result["precision"]["how"] in ("rule", "measured")
    parts = result["period_ms"]  # what each part of a period took, the step among them
    assert set(parts) >= {"simulate", "render", "resize", "encoder", "controller", "total"}
    for name in ("convergence.png", "replay.html", "diagram.dot"):
        assert (tmp_path / name).stat().st_size > 0


def test_benchmark_quick_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    _run("scripts/benchmark.py", "--quick", "--only", "render_fps_60x80", "station_fps_60x80",
         "--json", str(out))
    results = json.loads(out.read_text())
    assert set(results) == {"machine", "quick", "date", "results", "rows", "skipped",
                            "seconds", "roofline", "peaks", "notes"}
    assert results["quick"] is True and results["skipped"] == {}
    r = results["results"]
    assert set(r) == {"render_fps_60x80", "station_fps_60x80", "station_overhead_60x80"}
    for name in ("render_fps_60x80", "station_fps_60x80"):
        row = results["rows"][name]
        # No network runs in a station row; each row's time is part of the whole run's.
        assert (row["precision"], row["runtime"]) == ("-", "-"), row
        assert 0 <= row["seconds"] <= results["seconds"]
        assert math.isfinite(r[name]) and r[name] > 0
    # The overhead is derived from the two rows: rendering alone over the whole station.
    assert r["station_overhead_60x80"] == pytest.approx(
        r["render_fps_60x80"] / r["station_fps_60x80"] - 1.0, abs=1e-3)
    name, flags = precision_policy.cpu_info()
    machine = results["machine"]
    assert machine["cpu"] == name  # every JSON names the CPU and what it can run
    assert machine["amx"] == ("amx_bf16" in flags)
    assert machine["bf16_is_fast"] == precision_policy.bf16_is_fast()
    assert machine["cores"] == os.cpu_count()


def test_benchmark_json_on_a_full_disk_ends_in_one_line_keeping_the_results(small_disk):
    """On a disk that fills for real (a tmpfs): the measurements are printed as one line
    of JSON, then one error line names the file; no half-written file is left, and the
    same command writes it once space is freed."""
    out = small_disk.path / "bench.json"
    small_disk.fill()
    full = run_script("benchmark.py", "--quick", "--only", "render_fps_60x80", "--json", out)
    assert error_line(full) == (
        f"benchmark.py: error: Writing {out} failed ([Errno 28] No space left on device): "
        "nothing partial is left and bench.json was not written; the results are printed "
        "above as one line of JSON (save that line). The disk is full: free space and rerun "
        "the same command to measure again.")
    results = json.loads(full.stdout.strip().splitlines()[-1])
    assert results["results"]["render_fps_60x80"] > 0
    assert sorted(p.name for p in small_disk.path.iterdir()) == ["ballast"]
    small_disk.free()
    assert run_script("benchmark.py", "--quick", "--only", "render_fps_60x80", "--json",
                      out).returncode == 0
    assert json.loads(out.read_text())["results"]["render_fps_60x80"] > 0


def test_benchmark_json_says_why_a_row_was_skipped(tmp_path, monkeypatch):
    monkeypatch.setattr(precision_policy, "bf16_is_fast", lambda: False)  # a CPU without bf16 units
    out = tmp_path / "bench.json"
    skipped = ["encode_ms_sepn_60x80_bf16_channels_last",
               "train_step_ms_sepn_60x80_b16_bf16_channels_last"]
    benchmark_run.main(["--quick", "--only", *skipped, "--json", str(out)])
    results = json.loads(out.read_text())
    assert results["machine"]["bf16_is_fast"] is False
    assert set(results["skipped"]) == set(skipped)
    for name in skipped:  # a skipped row has a reason and no number
        assert "bf16" in results["skipped"][name] and "emulated" in results["skipped"][name]
        assert name not in results["results"] and name not in results["rows"]


def test_benchmark_rows_say_their_precision_and_skip_emulated_bf16(monkeypatch):
    benchmarks = benchmark_run.benchmarks
    monkeypatch.setattr(precision_policy, "bf16_is_fast", lambda: False)  # a CPU without bf16 units
    table = benchmarks(quick=True)
    bf16 = [name for name, row in table.items() if row.precision == "bf16"]
    assert "control_hz_sepn_wide_240x320_bf16" in bf16
    assert "train_step_ms_sepn_wide_240x320_b16_bf16_channels_last" in bf16
    for name in bf16:
        assert table[name].skip and "bf16" in table[name].skip, name
    for name, row in table.items():
        assert row.precision in ("-", "fp32", "bf16", "int8", "auto"), name
        assert row.runtime in ("-", *RUNTIMES), name
        assert (row.precision == "-") == (row.runtime == "-"), name  # a network has both
        if row.precision == "fp32" and row.runtime == "eager":
            assert row.skip is None, name
        if row.runtime not in ("-", "eager") and row.runtime not in available():
            assert "not installed" in row.skip, name  # says what to install
    monkeypatch.setattr(precision_policy, "bf16_is_fast", lambda: True)
    assert benchmarks(quick=True)["control_hz_sepn_wide_240x320_bf16"].skip is None


def test_servo_sweep_smoke(tmp_path):
    """A few servo steps per run, in this process: the sweep's table, logs and figure."""
    _run("scripts/servo_sweep.py", "--models", "oracle", "--methods", "gn,backprop",
         "--task-names", "task0", "--out", str(tmp_path), "--workers", "1", "--servo",
         "stop.max_steps=3")
    rows = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert {(r["model"], r["method"]) for r in rows} == {("oracle", "gn"), ("oracle", "backprop")}
    assert all(r["task"] == "task0" and int(r["iterations"]) <= 4 for r in rows)
    assert (tmp_path / "convergence.png").stat().st_size > 0
    assert len(list((tmp_path / "runs").glob("*.csv"))) == 2
    assert "| oracle | gn |" in (tmp_path / "summary.md").read_text()
    # The sweep folder feeds the combined convergence figure; a folder without a sweep
    # is refused by name.
    out = _run("studies/table1/convergence_figure.py", str(tmp_path), "--out",
               str(tmp_path / "fig.png")).stdout
    assert "(2 runs)" in out and (tmp_path / "fig.png").stat().st_size > 0
    bad = run_script("studies/table1/convergence_figure.py", tmp_path / "runs", "--out",
                     tmp_path / "x.png")
    assert bad.returncode != 0 and "summary.csv not found" in bad.stderr


@pytest.mark.slow
def test_servo_sweep_servos_to_the_goal(tmp_path):
    """The oracle servos task 0 to the goal in both methods, in two worker processes."""
    _run("scripts/servo_sweep.py", "--models", "oracle", "--methods", "gn,backprop",
         "--task-names", "task0", "--out", str(tmp_path), "--workers", "2")
    rows = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert {(r["model"], r["method"]) for r in rows} == {("oracle", "gn"), ("oracle", "backprop")}
    assert all(r["success"] == "True" for r in rows)
    assert (tmp_path / "convergence.png").stat().st_size > 0
    assert len(list((tmp_path / "runs").glob("*.csv"))) == 2
    table = (tmp_path / "summary.md").read_text()
    assert "| oracle | gn | 1/1 |" in table and "| oracle | backprop | 1/1 |" in table


def test_gpu_benchmark_runs_on_the_cpu(tmp_path):
    out = tmp_path / "gpu.json"
    # One thread: OpenMP threads that compete with other processes run many times slower.
    run_script("gpu_benchmark.py", "--device", "cpu", "--steps", "1", "--height", "60",
               "--width", "80", "--channels", "narrow", "--json", out, check=True)
    result = json.loads(out.read_text())
    measures = {f"{kind}_sepn_narrow_60x80{batch}_{precision}"
                for kind, batch in (("train_step_ms", "_b16"), ("encode_ms", ""),
                                    ("control_hz", ""))
                for precision in ("fp32", "bf16")}
    assert set(result) == {"device", "torch", "resolution", "channels"} | measures
    assert (result["device"], result["resolution"], result["channels"]) == \
        ("cpu", [60, 80], "narrow")
    assert all(math.isfinite(result[m]) and result[m] > 0 for m in measures)


@pytest.mark.parametrize("script", sorted(p.name for p in (REPO_ROOT / "scripts").glob("*.py")))
def test_each_script_only_calls_a_package_main(script):
    """A script's command line lives in the package (``main(argv)``), so tests and users
    call the same function the script does; the script itself holds no logic."""
    import ast

    from scripts_in_process import script_main

    path = REPO_ROOT / "scripts" / script
    main = script_main(path)
    assert main.__module__.startswith("sepn_drake."), (script, main.__module__)
    defined = [n.name for n in ast.parse(path.read_text()).body
               if isinstance(n, (ast.FunctionDef, ast.ClassDef))]
    assert defined == [], f"scripts/{script} defines {defined}: move them into the package"
