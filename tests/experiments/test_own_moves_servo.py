"""The finisher (own_moves) in the closed loop: the controller reads the model image and
the goal image on its own ports, moves in small commanded steps and stops on its own
estimate; off, the loop is the pose step alone."""

import numpy as np
import pytest

from sepn_drake.config import DIAGRAMS_DIR, MODELS_DIR, load_station_config
from sepn_drake.experiments import closed_loop
from sepn_drake.experiments.own_moves_eval import start_tasks
from sepn_drake.learning.checkpoints import CheckpointMismatch
from sepn_drake.task_set import load_tasks

DEPTH_ONLY = str(MODELS_DIR / "checkpoints" / "wrist" / "sepn_relative100.pt")
QUICK = {"own_moves.first": True, "own_moves.recover": False, "own_moves.rounds": 3,
         "own_moves.moves": 12, "runtime.precision": "fp32"}


@pytest.fixture(scope="module")
def config():
    return load_station_config(DIAGRAMS_DIR / "sim.yaml")


def test_a_depth_only_servo_reads_the_goal_image_with_the_finisher_on_by_default(config):
    model = closed_loop.load_servo_model(DEPTH_ONLY, config)
    servo = closed_loop.servo_config_for(model, "gn")
    assert servo.own_moves.enabled
    loop = closed_loop.build_servo_diagram(config, model, servo)
    # One goal input, the goal image, read by the encoder (its goal poses) and the controller.
    assert loop.goal_input.get_name() == "servo.goal_point_cloud"
    assert loop.controller.HasInputPort("point_cloud")
    assert loop.controller.HasInputPort("goal_point_cloud")
    off = closed_loop.build_servo_diagram(config, model, closed_loop.servo_config_for(
        model, "gn", {"own_moves.enabled": False}))
    assert not off.controller.HasInputPort("point_cloud")
    # Joint angles see the arm: the +JA servo and the oracle keep the pose step alone.
    for name in ("oracle", str(MODELS_DIR / "checkpoints" / "sepn_ja_cpu_60x80.pt")):
        assert not closed_loop.servo_config_for(
            closed_loop.load_servo_model(name, config), "gn").own_moves.enabled


def test_the_finisher_alone_homes_from_two_degrees_off_and_says_so(config):
    task = start_tasks(load_tasks(DIAGRAMS_DIR / "tasks_seed7.yaml")[:1], 2.0, far=False).tasks[0]
    record = closed_loop.run_task(config, DEPTH_ONLY, "gn", task, QUICK)
    assert record["own_moves_fired"] and record["iterations"] == 0  # no pose step
    assert record["stop_reason"].startswith("pose step: skipped")
    errors = np.asarray(record["final_joint_error_deg"])[:6]
    initial = np.degrees(np.abs(np.asarray(task.start) - task.goal))[:6]
    assert errors.max() < initial.max() and record["success"], (errors, initial)
    assert record["steps"] > QUICK["own_moves.moves"] and record["max_joint_speed"] <= 1.0
    assert record["sim_time_s"] == pytest.approx(record["steps"] / 30.0)


def test_the_finisher_is_refused_where_it_cannot_serve(config):
    model = closed_loop.load_servo_model("oracle", config)
    servo = closed_loop.servo_config_for(model, "gn", {"own_moves.enabled": True})
    with pytest.raises(CheckpointMismatch, match="own_moves"):
        closed_loop.build_servo_diagram(config, model, servo)


def test_sweeps_count_the_finisher_and_the_time_to_success():
    from sepn_drake.experiments import sweep

    records = [{"success": True, "own_moves_fired": True, "own_moves_recovered": False,
                "steps": 300, "sim_time_s": 10.0},
               {"success": True, "own_moves_fired": True, "own_moves_recovered": True,
                "steps": 900, "sim_time_s": 30.0},
               {"success": False, "own_moves_fired": True, "own_moves_recovered": True,
                "steps": 4500, "sim_time_s": 150.0},
               {"success": True, "own_moves_fired": False, "steps": 60, "sim_time_s": 2.0}]
    assert sweep.own_moves_counts(records) == {"fired": 3, "home": 2, "recovery_fired": 2,
                                               "recovery_home": 1}
    t = sweep.time_to_success(records)
    assert (t["runs"], t["median_steps"], t["max_steps"]) == (3, 300, 900)
    assert (t["median_s"], t["max_s"]) == pytest.approx((10.0, 30.0))
    assert sweep.time_to_success([{"success": False}]) == {"runs": 0}


def test_the_measures_start_about_each_goal_with_w2_held():
    tasks = load_tasks(DIAGRAMS_DIR / "tasks.yaml")
    near = start_tasks(tasks, 5.0, far=False)
    far = start_tasks(tasks, 2.0, far=True)
    for task, a, b in zip(tasks, near.tasks, far.tasks, strict=True):
        assert a.goal[6] == b.goal[6] == pytest.approx(task.start[6], abs=1e-6)
        offset = np.degrees(np.subtract(a.start, a.goal))
        assert np.all(np.abs(offset[:6]) <= 5.0 + 1e-3) and offset[6] == pytest.approx(0)
        far_offset = np.degrees(np.subtract(b.start, b.goal))
        assert 30 - 1e-3 <= abs(far_offset[4]) <= 90 + 1e-3
        assert np.all(np.abs(far_offset[[0, 1, 2, 3, 5]]) <= 2.0 + 1e-3)
    assert start_tasks(tasks, 5.0, far=False).tasks[3].start == near.tasks[3].start  # seeded
