"""The 11 tasks and the true-pose oracle servo closing the loop through the station."""

import numpy as np
import pytest

from sepn_drake.control.closed_loop import run_task
from sepn_drake.control.tasks import ServoTask, TaskError, check_task, load_tasks
from sepn_drake.sim.station import make_station


def test_tasks_file_has_11_tasks_of_about_30_degrees(station):
    tasks = load_tasks()
    assert len(tasks) == 11
    errors = [np.degrees(np.abs(np.subtract(t.goal, t.start))).mean() for t in tasks]
    assert 25 <= np.mean(errors) <= 35
    for task in tasks:
        check_task(station, task)  # inside the limits and every link in view


def test_bad_goals_are_named(station, sim_config):
    start = sim_config.arm.initial_positions
    with pytest.raises(TaskError, match="right_e1"):
        check_task(station, ServoTask("limits", start, [0.75, -0.3, 0, 3.0, 0, 0.5, 0]))
    with pytest.raises(TaskError, match="does not see"):
        check_task(station, ServoTask("view", start, [-1.5, -0.3, 0, 1.3, 0, 0.5, 0]))


@pytest.mark.parametrize("method", ["gn", "backprop"])
def test_oracle_servo_solves_task0(sim_config, method):
    result = run_task(sim_config, "oracle", method, load_tasks()[0])
    assert result["success"], result["final_joint_error_deg"]
    assert result["stop_reason"] == "converged"
    assert 10 < result["iterations"] < 200
    assert result["initial_mean_error_deg"] > 20


def test_tasks_load_from_any_file(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("tasks:\n- name: a\n  start: [0.75, -0.3, 0, 1.3, 0, 0.5, 0]\n"
                    "  goal: [0.85, -0.2, 0.1, 1.2, 0.1, 0.4, 0.1]\n")
    (task,) = load_tasks(path)
    assert task.name == "a"
    check_task(make_station(), task)


def test_sweep_labels_tell_same_named_checkpoints_apart():
    from sepn_drake.control.sweep import model_labels

    assert model_labels(["oracle", "models/sepn.pt"]) == ["oracle", "sepn"]
    assert model_labels(["runs/a/best.pt", "runs/b/best.pt", "oracle"]) == \
        ["a_best", "b_best", "oracle"]
    with pytest.raises(ValueError, match="clashing"):
        model_labels(["runs/a/best.pt", "runs/a/best.pt"])
