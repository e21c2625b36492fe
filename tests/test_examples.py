"""The examples run, and do what they say."""

import importlib.util

import numpy as np

from sepn_drake.config import MODELS_DIR, REPO_ROOT
from sepn_drake.control.closed_loop import run_task
from sepn_drake.control.tasks import load_tasks


def _example(name):
    spec = importlib.util.spec_from_file_location(name, REPO_ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_servo_to_goal_image_converges_as_the_servo_diagram_does(sim_config):
    """Its own diagram, the goal from a second camera: the depth-only SE3-Pose-Net reaches
    task 0's goal, step for step as run_task's diagram (goal fixed on a port) does."""
    result = _example("servo_to_goal_image").main(["--task", "0", "--max-steps", "100"])
    assert result["reason"] == "converged"
    assert result["errors"][-1] < 1e-4 * result["errors"][0]
    assert max(result["joint_error_deg"]) < 1.5
    reference = run_task(sim_config, str(MODELS_DIR / "checkpoints" / "sepn_cpu_60x80.pt"),
                         "gn", load_tasks()[0], servo_overrides={"max_steps": 100})
    np.testing.assert_array_equal(result["errors"], reference["pose_errors"])
