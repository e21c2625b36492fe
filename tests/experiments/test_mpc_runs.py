"""PoseMPC in the real servo diagram with the oracle (``--methods mpc``): keep-out tasks'
runs and the sweep's method."""

import numpy as np
import pytest

from sepn_drake.config import DIAGRAMS_DIR
from sepn_drake.experiments import closed_loop, sweep
from sepn_drake.experiments.closed_loop import run_task
from sepn_drake.task_set import ServoTask, load_tasks


def _keepout_task():
    task = load_tasks(DIAGRAMS_DIR / "tasks_keepout_dev_seed8.yaml")[0]
    assert task.keepout  # the family's tasks carry their box
    return task


def test_oracle_runs_count_keepout_violations_with_the_true_link_poses(sim_config):
    """Gauss-Newton crosses the task's box: its run fails on the violations however close it
    ends (a short run: the box is half way)."""
    task = _keepout_task()
    result = run_task(sim_config, "oracle", "gn", task, servo_overrides={"stop.max_steps": 30})
    assert result["keepout_violations"] > 0 and not result["success"]
    assert result["keepout_boxes"] == task.keepout
    assert np.shape(result["link_origins"])[1:] == (7, 3)
    assert result["compute_ms_mean"] > 0


@pytest.mark.slow
def test_oracle_mpc_servos_a_keepout_task_without_violation(sim_config):
    result = run_task(sim_config, "oracle", "mpc", _keepout_task())
    assert result["success"] and result["keepout_violations"] == 0
    assert result["max_joint_speed"] <= 1.0 + 1e-9


def test_the_sweep_accepts_method_mpc(monkeypatch, tmp_path):
    calls = []

    def fake_run_task(config, model, method, task, servo_overrides=None, meshcat=None):
        calls.append((method, task.name, servo_overrides))
        return {"task": task.name, "model": model, "method": method, "success": True,
                "iterations": 1, "stop_reason": "converged", "servo_failed": False,
                "final_joint_error_deg": [0.0] * 7, "initial_mean_error_deg": 1.0,
                "final_mean_error_deg": 0.0, "pose_errors": [1.0],
                "joint_errors_deg": [[1.0] * 7, [0.0] * 7], "controlled_joints": [0],
                "keepout_violations": 0, "compute_ms_mean": 2.0,
                "control_hz": 30.0, "wall_s": 0.1}

    monkeypatch.setattr(closed_loop, "run_task", fake_run_task)
    monkeypatch.delenv("RANK", raising=False)
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    sweep.main(["--models", "oracle", "--methods", "gn,mpc", "--task-names", "task0",
                "--servo", "mpc.planner=ilqr", "--out", str(tmp_path)])
    assert [c[:2] for c in calls] == [("gn", "task0"), ("mpc", "task0")]
    assert calls[0][2] == {"mpc.planner": "ilqr"}
    assert "| oracle | mpc | 1/1 |" in (tmp_path / "summary.md").read_text()
    with pytest.raises(SystemExit):
        sweep.main(["--models", "oracle", "--methods", "mpcc", "--out", str(tmp_path)])


def test_keepout_tasks_load_and_other_tasks_have_none():
    assert load_tasks()[0].keepout == []
    assert all(len(box) == 6 for box in _keepout_task().keepout)
    assert ServoTask().keepout == []

