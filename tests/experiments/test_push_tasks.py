"""Push tasks, the scripted push, the push loop and the oracle's planner (issue 34).

The rules are checked here with object_scene's own functions, not with the generator's
check, so that a generator that breaks them is caught."""

import json

import numpy as np
import pytest

from sepn_drake.config import DIAGRAMS_DIR, ConfigError, load_station_config
from sepn_drake.control.push_scripted import ANGLE_TOLERANCE, POSITION_TOLERANCE
from sepn_drake.experiments.push_loop import (
    FAILURE_CLASSES,
    PushLoop,
    failure_class,
    run_push_sweep,
    run_push_task,
)
from sepn_drake.experiments.push_tasks import (
    PushTaskError,
    PushTaskSet,
    generate_push_tasks,
    goal_depth_image,
    hand_position,
    load_push_tasks,
    object_pose,
    start_contacts,
    write_push_tasks,
)
from sepn_drake.sim.object_scene import in_view, planar_error
from sepn_drake.sim.station import joint_limits

TASK_FILES = [DIAGRAMS_DIR / "push_tasks.yaml", DIAGRAMS_DIR / "push_tasks_dev_seed8.yaml"]


def _rule_problems(config, station, task) -> list[str]:
    """The issue's rules, checked directly."""
    from sepn_drake.data.motions import in_view_box

    problems = []
    X0, Xg = object_pose(config, task.object_start), object_pose(config, task.object_goal)
    hand = hand_position(station, task.arm_start)
    if np.linalg.norm(hand[:2] - X0[:2, 3]) > 0.10:
        problems.append("hand farther than 10 cm")
    if hand[2] <= config.object.table.top_z:
        problems.append("hand below the table top")
    if start_contacts(station, task, config):
        problems.append("arm touches at the start")
    distance, angle = planar_error(X0, Xg)
    if not 0.05 <= distance <= 0.15:
        problems.append(f"goal {distance:.3f} m away")
    if angle > np.radians(30.0):
        problems.append(f"goal turned {np.degrees(angle):.1f} deg")
    if not (in_view(config, X0) and in_view(config, Xg)):
        problems.append("box out of view")
    lower, upper = joint_limits(station)
    lo, hi = in_view_box(config, lower, upper)
    q0 = np.asarray(task.arm_start)
    if np.any(q0 < lo - 1e-6) or np.any(q0 > hi + 1e-6):
        problems.append("arm start outside the sampling box")
    return problems


def test_generated_tasks_keep_the_rules_and_repeat_for_a_seed(push_config, push_station):
    task_set = generate_push_tasks(push_config, 1, seed=5)
    (task,) = task_set.tasks
    assert _rule_problems(push_config, push_station, task) == []
    assert len(task.arm_goal) == 7 and 1 <= len(task.pushes) <= 2
    assert np.all(np.isfinite(task.arm_goal))
    assert generate_push_tasks(push_config, 1, seed=5).tasks == [task]


@pytest.mark.parametrize("path", TASK_FILES, ids=lambda p: p.name)
def test_the_task_files_keep_the_rules(push_config, push_station, path):
    tasks = load_push_tasks(path)
    assert len(tasks) == {"push_tasks.yaml": 11, "push_tasks_dev_seed8.yaml": 33}[path.name]
    for task in tasks:
        assert _rule_problems(push_config, push_station, task) == [], task.name


def test_yaml_round_trip(tmp_path):
    tasks = load_push_tasks(TASK_FILES[0])[:3]
    path = tmp_path / "push_tasks.yaml"
    write_push_tasks(path, PushTaskSet(seed=2018, config="push.yaml", draws=5, tasks=tasks),
                     "# a header\n")
    again = load_push_tasks(path)
    assert [t.__dict__ for t in again] == [t.__dict__ for t in tasks]


def test_a_bad_key_names_the_file_and_the_key(tmp_path):
    text = TASK_FILES[0].read_text().replace("object_goal:", "object_gaol:", 1)
    path = tmp_path / "bad_key.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"bad_key\.yaml.*object_gaol"):
        load_push_tasks(path)


def test_a_short_pose_names_the_file_and_the_key(tmp_path):
    lines = TASK_FILES[0].read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if "object_start:" in line)
    lines[i] = "  object_start: [0.7, -0.3]"
    path = tmp_path / "short.yaml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PushTaskError, match=r"short\.yaml.*task0.*object_start must have 3"):
        load_push_tasks(path)


def test_goal_depth_image_shows_the_goal_scene(push_config, push_station):
    task = load_push_tasks(TASK_FILES[0])[0]
    context = push_station.CreateDefaultContext()
    cloud, depth = goal_depth_image(push_station, context, task, push_config)
    c = push_config.camera
    assert cloud.shape == (3, c.height, c.width)
    assert depth.shape == (c.sensor_height, c.sensor_width)
    # The box's pixels are in the model's part image (part 8) at the goal.
    parts = push_station.GetOutputPort("camera.part_image").Eval(context)
    assert (parts == 8).sum() > 10
    assert np.isfinite(depth).any() and (cloud[2] > 0).any()


@pytest.fixture(scope="module")
def scripted_record(push_config):
    task = load_push_tasks(TASK_FILES[0])[1]  # one push of 8.5 cm
    return run_push_task(push_config, task, "scripted", time_limit=10.0)


def test_the_scripted_push_brings_the_box_toward_its_goal(scripted_record):
    r = scripted_record
    assert r["position_error"] < 0.5 * r["initial_position_error"]
    assert r["angle_error_deg"] < r["initial_angle_error_deg"]
    assert r["success"] and r["failure"] == "converged"
    # The box's path starts at the start and ends where the record says.
    assert r["trajectory"][-1][1:] == r["final_object"]


def test_a_push_loop_record_has_its_fields(scripted_record):
    expected = {"task", "controller", "success", "failure", "position_error",
                "angle_error_deg", "initial_position_error", "initial_angle_error_deg",
                "time_s", "control_hz", "trajectory", "final_object", "goal_object",
                "lost", "pushes", "wall_s", "stop_reason", "noisy"}
    assert expected <= set(scripted_record)
    assert scripted_record["failure"] in FAILURE_CLASSES
    assert scripted_record["control_hz"] > 30  # a step takes well under a period
    t = np.array(scripted_record["trajectory"])
    assert t.shape[1] == 4 and np.all(np.diff(t[:, 0]) > 0)


def test_failure_classes():
    base = {"success": False, "lost": "", "controller_done": False,
            "initial_position_error": 0.1, "initial_angle_error_deg": 20.0}
    assert failure_class({**base, "success": True, "position_error": 0.01,
                          "angle_error_deg": 2.0}) == "converged"
    assert failure_class({**base, "lost": "out of view", "position_error": 0.3,
                          "angle_error_deg": 2.0}) == "object_lost"
    near = {"position_error": 1.5 * POSITION_TOLERANCE,
            "angle_error_deg": np.degrees(1.5 * ANGLE_TOLERANCE)}
    assert failure_class({**base, **near}) == "near_miss"
    assert failure_class({**base, "position_error": 0.09,
                          "angle_error_deg": 20.0}) == "no_progress"
    assert failure_class({**base, "position_error": 0.05, "angle_error_deg": 5.0}) \
        == "timeout"
    assert failure_class({**base, "controller_done": True, "position_error": 0.05,
                          "angle_error_deg": 5.0}) == "stopped"


def test_a_sweep_writes_results_and_summary_and_resumes(tmp_path):
    out = tmp_path / "sweep"
    records = run_push_sweep(TASK_FILES[0], "scripted", DIAGRAMS_DIR / "push.yaml", out,
                             time_limit=1.0, task_names=["task2"], log=None)
    assert [r["task"] for r in records] == ["task2"]
    lines = (out / "results.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["task"] == "task2"
    assert "successes: **0/1**" in (out / "summary.md").read_text()
    # Run again: the finished task is kept, not redone.
    again = run_push_sweep(TASK_FILES[0], "scripted", DIAGRAMS_DIR / "push.yaml", out,
                           time_limit=1.0, task_names=["task2"], log=None)
    assert len(again) == 1 and len((out / "results.jsonl").read_text().splitlines()) == 1
    with pytest.raises(ValueError, match="other settings"):
        run_push_sweep(TASK_FILES[0], "scripted", DIAGRAMS_DIR / "push.yaml", out,
                       time_limit=2.0, task_names=["task2"], log=None)


def test_the_noisy_station_runs(tmp_path):
    config = load_station_config(DIAGRAMS_DIR / "push_noisy.yaml")
    assert config.noise.enabled and config.object is not None
    task = load_push_tasks(TASK_FILES[0])[0]
    record = run_push_task(config, task, "scripted", time_limit=1.0)
    assert record["noisy"] and len(record["trajectory"]) == 11


def test_a_controller_with_an_unknown_input_is_refused(push_config):
    from pydrake.systems.framework import LeafSystem

    class Odd(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorInputPort("joint_torques", 7)
            self.DeclareVectorOutputPort("velocity_command", 7,
                                         lambda context, out: out.SetFromVector(np.zeros(7)))

    with pytest.raises(ValueError, match="joint_torques"):
        PushLoop(push_config, lambda config, station: Odd())
    with pytest.raises(ValueError, match="unknown push controller 'learnt'"):
        PushLoop(push_config, "learnt")


def test_the_oracle_plans_a_push_its_model_says_helps(push_config):
    from sepn_drake.experiments.push_oracle import OraclePlanner, OracleSettings, cost

    task = load_push_tasks(TASK_FILES[0])[1]
    planner = OraclePlanner(push_config, OracleSettings(samples=3, iterations=1))
    X0, Xg = object_pose(push_config, task.object_start), object_pose(push_config,
                                                                      task.object_goal)
    push = planner(X0, Xg, np.asarray(task.arm_start), 0)
    assert push is not None and planner.evaluations == [3]
    before, predicted = planner.costs[0]
    assert before == pytest.approx(cost(X0, Xg)) and predicted < 0.5 * before


@pytest.mark.slow
def test_the_oracle_reaches_a_goal(push_config):
    task = load_push_tasks(TASK_FILES[0])[1]
    record = run_push_task(push_config, task, "oracle", time_limit=20.0)
    assert record["success"] and max(record["model_evaluations"]) <= 20


def test_a_sweep_with_replays_shows_the_box_and_plots_its_error(tmp_path):
    out = tmp_path / "replayed"
    run_push_sweep(TASK_FILES[0], "scripted", DIAGRAMS_DIR / "push.yaml", out,
                   time_limit=0.5, task_names=["task2"], log=None, replays=True)
    html = (out / "replays" / "task2.html").read_text()
    assert "object" in html and "table" in html  # the box and its table are in the scene
    assert (out / "convergence.png").stat().st_size > 10_000


@pytest.mark.parametrize("model", ["push_sepn", "push_sepn_ja"])
def test_the_learned_push_servo_runs_in_the_loop(model):
    from sepn_drake.config import MODELS_DIR
    from sepn_drake.experiments.push_loop import learned_controller

    config = load_station_config(DIAGRAMS_DIR / "push.yaml")
    task = load_push_tasks(TASK_FILES[0])[0]
    build = learned_controller(MODELS_DIR / "checkpoints" / "push" / f"{model}.pt")
    record = run_push_task(config, task, build, time_limit=0.5)
    assert record["controller"] == f"learned:{model}.pt"
    assert record["steps"] >= 7 and np.isfinite(record["control_hz"])  # 15 Hz for 0.5 s
