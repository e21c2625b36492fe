"""Servoing from trained checkpoints: loading, running in the loop, refusing a mismatch."""

import copy

import numpy as np
import pytest
from synthetic_data import SyntheticPairs

from sepn_drake.config import MODELS_DIR
from sepn_drake.experiments.closed_loop import run_task
from sepn_drake.learning.checkpoints import CheckpointMismatch
from sepn_drake.learning.models import ModelConfig
from sepn_drake.learning.train_config import TrainConfig
from sepn_drake.learning.training import train
from sepn_drake.sim.camera import CameraGeometry
from sepn_drake.task_set import load_tasks


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory, sim_config):
    out = {}
    for kind in ("sepn", "flow", "sepn_ja"):
        data = SyntheticPairs(8, height=60, width=80)
        # As if recorded by this station.
        data.intrinsics = CameraGeometry.from_config(sim_config.camera).model
        config = TrainConfig(model=ModelConfig(kind=kind, height=60, width=80), iterations=2,
                             batch_size=2, val_every=2, val_batches=1, checkpoint_every=2,
                             log_every=1, min_moving=10, threads=1)
        path = tmp_path_factory.mktemp(kind)
        train(config, data, SyntheticPairs(4, height=60, width=80, seed=1), path,
              progress=False)
        out[kind] = path / "best.pt"
    return out


STOP_REASONS = ("converged", "maximum steps", "non-finite error", "initial error too small",
                "error rose", "bad observation", "model")


@pytest.mark.parametrize("kind", ["sepn", "flow"])
def test_checkpoint_servos_in_the_loop(checkpoints, sim_config, kind):
    """An untrained checkpoint runs in the loop: one pose error per iteration, a joint
    history from the task's start, and a stop for a reason within the step budget."""
    task = load_tasks()[0]
    result = run_task(sim_config, str(checkpoints[kind]), "gn", task,  # the pose step alone
                      servo_overrides={"stop.max_steps": 3, "own_moves.enabled": False})
    n = result["iterations"]
    assert 1 <= n <= 3 + 1 and len(result["pose_errors"]) == n
    assert all(np.isfinite(result["pose_errors"])) or result["servo_failed"]
    history = np.array(result["joint_errors_deg"])
    assert history.shape == (n + 1, 7)  # the joints at every iteration, and at the end
    start = np.degrees(np.abs(np.subtract(task.start, task.goal)))
    np.testing.assert_allclose(history[0], start, atol=0.05)  # it starts at the task's start
    assert result["final_joint_error_deg"] == pytest.approx(history[-1].tolist(), abs=1e-3)
    assert result["stop_reason"].startswith(STOP_REASONS), result["stop_reason"]
    assert result["servo_failed"] == (result["stop_reason"] not in ("converged",
                                                                     "maximum steps"))
    # What the net ran in and why (the flow net: fp32 by rule, its control in the decoder).
    precision = result["precision"]
    assert precision["requested"] == "auto" and precision["used"] in ("fp32", "bf16")
    assert precision["how"] in ("rule", "measured") and precision["why"]
    if kind == "flow":
        assert (precision["used"], precision["how"]) == ("fp32", "rule")


def test_shipped_checkpoint_servos_toward_the_goal(sim_config):
    """The main job in a few steps (its whole run is test_scripts' slow
    test_main_job_servos_task0): the shipped +JA model lowers the pose error at every step
    and brings the arm closer to the goal."""
    model = str(MODELS_DIR / "checkpoints" / "sepn_ja_cpu_60x80.pt")
    result = run_task(sim_config, model, "gn", load_tasks()[0], {"stop.max_steps": 5})
    errors = result["pose_errors"]
    assert result["stop_reason"] == "maximum steps" and len(errors) == 6
    assert all(b < a for a, b in zip(errors, errors[1:])), errors
    assert result["final_mean_error_deg"] < result["initial_mean_error_deg"] - 2.0
    assert result["controlled_joints"] == list(range(7)) and not result["servo_failed"]


def test_controlled_joints_follow_what_the_checkpoint_holds(checkpoints, sim_config):
    """All seven joints for a +JA model, top six without, whatever the file is called."""
    from sepn_drake.experiments.closed_loop import load_servo_model, servo_config_for

    def joints(name):
        return servo_config_for(load_servo_model(name, sim_config), "gn").controlled_joints

    assert "_ja" not in checkpoints["sepn_ja"].name  # best.pt
    assert joints(str(checkpoints["sepn_ja"])) == list(range(7))
    assert joints(str(checkpoints["sepn"])) == list(range(6))
    assert joints("oracle") == list(range(7))
    # The target frame holds the joints the servo cannot move at their start values.
    task = load_tasks()[0]
    six = run_task(sim_config, str(checkpoints["sepn"]), "gn", task,
                   servo_overrides={"stop.max_steps": 1})
    assert six["target_positions"][:6] == pytest.approx(list(task.goal[:6]), abs=1e-6)
    assert six["target_positions"][6] == pytest.approx(task.start[6], abs=1e-6)
    seven = run_task(sim_config, str(checkpoints["sepn_ja"]), "gn", task,
                     servo_overrides={"stop.max_steps": 1})
    assert seven["target_positions"] == pytest.approx(list(task.goal), abs=1e-6)


def test_a_servo_run_reads_its_checkpoint_once(checkpoints, sim_config, monkeypatch):
    import torch

    reads, load = [], torch.load

    def counting_load(f, *args, **kwargs):
        reads.append(str(f))
        return load(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", counting_load)
    run_task(sim_config, str(checkpoints["sepn_ja"]), "gn", load_tasks()[0],
             servo_overrides={"stop.max_steps": 1})
    assert reads == [str(checkpoints["sepn_ja"])]


def test_checkpoint_for_another_resolution_is_refused(checkpoints, sim_config_240x320):
    with pytest.raises(CheckpointMismatch, match="60x80, but this setting is 240x320"):
        run_task(sim_config_240x320, str(checkpoints["sepn"]), "gn", load_tasks()[0])


def test_checkpoint_for_another_camera_is_refused(checkpoints, sim_config):
    other = copy.deepcopy(sim_config)
    other.camera.reference_focal = 525.0  # the real Xtion's focal length
    with pytest.raises(CheckpointMismatch, match="another camera"):
        run_task(other, str(checkpoints["sepn"]), "gn", load_tasks()[0])


def test_unknown_model_is_named(sim_config):
    with pytest.raises(FileNotFoundError, match="neither 'oracle' nor"):
        run_task(sim_config, "no_such_model.pt", "gn", load_tasks()[0])


def test_exported_checkpoint_is_smaller_and_servos(checkpoints, sim_config, tmp_path):
    from sepn_drake.learning.checkpoints import export_checkpoint, load_checkpoint

    exported = export_checkpoint(checkpoints["sepn"], tmp_path / "shipped.pt")
    assert exported.stat().st_size < checkpoints["sepn"].stat().st_size
    assert "optimizer" not in load_checkpoint(exported)
    runs = [run_task(sim_config, str(path), "gn", load_tasks()[0],
                     servo_overrides={"stop.max_steps": 2})
            for path in (exported, checkpoints["sepn"])]
    assert runs[0]["iterations"] >= 1
    # The same weights: the exported copy servos exactly as its source.
    assert runs[0]["pose_errors"] == runs[1]["pose_errors"]
    assert runs[0]["joint_errors_deg"] == runs[1]["joint_errors_deg"]


def test_servo_result_does_not_depend_on_the_callers_torch_threads(sim_config):
    """A sweep's worker (1 thread) and a direct run (2 threads) must give the same run."""
    import torch

    from sepn_drake.config import MODELS_DIR

    model = str(MODELS_DIR / "checkpoints" / "sepn_cpu_60x80.pt")
    task = load_tasks()[0]
    before = torch.get_num_threads()
    runs = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            runs.append(run_task(sim_config, model, "gn", task, {"stop.max_steps": 8}))
            assert torch.get_num_threads() == threads  # the caller's setting is restored
    finally:
        torch.set_num_threads(before)
    assert runs[0]["pose_errors"] == runs[1]["pose_errors"]
    assert runs[0]["joint_errors_deg"] == runs[1]["joint_errors_deg"]
    assert runs[0]["model_inputs"] == "depth"


def test_period_parts_time_a_shipped_joint_angle_model(sim_config):
    """The main job's per-part report, on the shipped +JA net (it reads joint angles)."""
    from sepn_drake.config import DIAGRAMS_DIR, MODELS_DIR
    from sepn_drake.experiments.closed_loop import load_servo_model
    from sepn_drake.experiments.loop_timing import LOOP_PARTS, closed_loop_parts

    net = load_servo_model(str(MODELS_DIR / "checkpoints" / "sepn_ja_cpu_60x80.pt"),
                           sim_config).net
    parts = closed_loop_parts(DIAGRAMS_DIR / "sim.yaml", 60, 80, (240, 320), frames=2,
                              net=net)
    assert all(parts[p] > 0 for p in LOOP_PARTS)
    assert parts["real_camera"] < parts["sensor"] < parts["total"]
    assert parts[parts["bound"]] == max(parts[p] for p in LOOP_PARTS)
