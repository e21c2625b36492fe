"""The 11 tasks and the true-pose oracle servo closing the loop through the station."""

import numpy as np
import pytest

from sepn_drake.experiments.closed_loop import run_task
from sepn_drake.experiments.tasks import check_task
from sepn_drake.sim.station import make_station
from sepn_drake.task_set import ServoTask, TaskError, load_tasks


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
    # One error per step; the joints each step read, and where the arm ended.
    assert len(result["pose_errors"]) == result["iterations"]
    assert len(result["joint_errors_deg"]) == result["iterations"] + 1
    assert result["pose_errors"][-1] < 1e-4 * result["pose_errors"][0]
    assert result["precision"] is None  # no net runs


@pytest.mark.parametrize("model,source,controller_inputs", [
    ("oracle", "true_poses", ["poses", "goal_poses"]),
    # A depth-only SE3-Pose-Net's controller reads the images too (the finisher, own_moves).
    ("sepn_cpu_60x80.pt", "encoder", ["poses", "goal_poses", "point_cloud", "goal_point_cloud"]),
    ("table1_sensor/se3net_ja.pt", None,
     ["point_cloud", "joint_angles", "part_image", "link_poses", "goal_link_poses"]),
])
def test_servo_diagram_wires_a_pose_source_and_controller_to_the_integrator(
        sim_config, model, source, controller_inputs):
    from sepn_drake.config import MODELS_DIR
    from sepn_drake.experiments.closed_loop import (
        build_servo_diagram,
        load_servo_model,
        servo_config_for,
    )

    name = model if model == "oracle" else str(MODELS_DIR / "checkpoints" / model)
    servo_model = load_servo_model(name, sim_config)
    loop = build_servo_diagram(sim_config, servo_model, servo_config_for(servo_model, "gn"))
    diagram = loop.diagram
    assert [diagram.get_input_port(i).get_name() for i in range(diagram.num_input_ports())] \
        == [f"servo.{controller_inputs[-1]}"]  # the goal arrives on a port
    controller = diagram.GetSubsystemByName("controller")
    assert [controller.get_input_port(i).get_name()
            for i in range(controller.num_input_ports())] == controller_inputs
    wires = {(a.get_name(), a.get_input_port(i).get_name()):
             (b.get_name(), b.get_output_port(o).get_name())
             for (a, i), (b, o) in diagram.connection_map().items()}
    assert wires[("station", "baxter.velocity_command")] == ("controller", "joint_velocities")
    if source:
        assert wires[("controller", "poses")] == (source, "poses")
    if source and "point_cloud" in controller_inputs:  # the finisher reads the live image
        assert wires[("controller", "point_cloud")] == ("station", "camera.point_cloud_image")
    if not source:
        assert wires[("controller", "point_cloud")] == ("station", "camera.point_cloud_image")


def test_tasks_load_from_any_file(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("tasks:\n- name: a\n  start: [0.75, -0.3, 0, 1.3, 0, 0.5, 0]\n"
                    "  goal: [0.85, -0.2, 0.1, 1.2, 0.1, 0.4, 0.1]\n")
    (task,) = load_tasks(path)
    assert task.name == "a"
    check_task(make_station(), task)


def test_sweep_labels_tell_same_named_checkpoints_apart():
    from sepn_drake.experiments.sweep import model_labels

    assert model_labels(["oracle", "models/sepn.pt"]) == ["oracle", "sepn"]
    assert model_labels(["runs/a/best.pt", "runs/b/best.pt", "oracle"]) == \
        ["a_best", "b_best", "oracle"]
    with pytest.raises(ValueError, match="clashing"):
        model_labels(["runs/a/best.pt", "runs/a/best.pt"])
