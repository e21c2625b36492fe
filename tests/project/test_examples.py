"""The examples run, and do what they say."""

import importlib.util

import numpy as np
import pytest

from sepn_drake.config import REPO_ROOT
from sepn_drake.experiments.closed_loop import run_task
from sepn_drake.task_set import load_tasks


def _example(name):
    spec = importlib.util.spec_from_file_location(name, REPO_ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _same_as_run_task(sim_config, max_steps, own_moves=True, rounds=2):
    example = _example("servo_to_goal_image")
    quick = {"own_moves.rounds": rounds, "own_moves.min_rounds": 1, "own_moves.recover": False}
    argv = ["--task", "0", "--max-steps", str(max_steps)]
    if not own_moves:
        argv.append("--no-own-moves")
    servo = example.servo_config_for  # the example's settings, the finisher's quick ones
    example.servo_config_for = lambda model, method, overrides: servo(
        model, method, {**overrides, **quick})
    result = example.main(argv)
    reference = run_task(sim_config, str(example.DEPTH_ONLY), "gn", load_tasks()[0],
                         servo_overrides={"stop.max_steps": max_steps, **quick,
                                          "own_moves.enabled": own_moves})
    np.testing.assert_array_equal(result["errors"], reference["pose_errors"])
    assert result["steps"] == reference["steps"]  # the finisher's moves too
    np.testing.assert_allclose(result["joint_error_deg"],
                               np.asarray(reference["final_joint_error_deg"])[:6], atol=2e-3)
    return result


def test_servo_to_goal_image_steps_as_the_servo_diagram_does(sim_config):
    """Its own diagram, the goal from a second camera: step for step what run_task's
    diagram (goal fixed on a port) does, the error falling. The fast form of the next."""
    result = _same_as_run_task(sim_config, 15)
    assert len(result["errors"]) >= 15
    assert result["errors"][-1] < 0.7 * result["errors"][0]
    assert result["steps"] > len(result["errors"])  # then its own moves


@pytest.mark.slow
def test_servo_to_goal_image_converges_as_the_servo_diagram_does(sim_config):
    """... and the depth-only SE3-Pose-Net reaches task 0's goal."""
    result = _same_as_run_task(sim_config, 100, own_moves=False)
    assert result["reason"] == "converged"
    assert result["errors"][-1] < 1e-4 * result["errors"][0]
    assert max(result["joint_error_deg"]) < 1.5


def test_servo_to_goal_image_with_the_goal_relative_estimator_steps_as_the_servo_diagram_does(
        sim_config):
    """One encoder reading both images (the goal on its goal_point_cloud port): step for
    step what run_task's diagram does with the same estimator."""
    from sepn_drake.config import MODELS_DIR

    estimator = str(MODELS_DIR / "checkpoints" / "goal_relative" / "goal_relative.pt")
    example = _example("servo_to_goal_image")
    result = example.main(["--task", "0", "--max-steps", "10", "--goal-relative", estimator,
                           "--no-own-moves"])
    reference = run_task(sim_config, str(example.DEPTH_ONLY), "gn", load_tasks()[0],
                         servo_overrides={"stop.max_steps": 10, "own_moves.enabled": False,
                                          "goal_relative.checkpoint": estimator})
    np.testing.assert_array_equal(result["errors"], reference["pose_errors"])
    assert result["errors"][-1] < result["errors"][0]
