"""Servoing from trained checkpoints: loading, running in the loop, refusing a mismatch."""

import copy

import pytest
from synthetic_data import SyntheticPairs

from sepn_drake.control.closed_loop import run_task
from sepn_drake.control.tasks import load_tasks
from sepn_drake.learning.models import ModelConfig
from sepn_drake.learning.training import CheckpointMismatch, TrainConfig, train
from sepn_drake.sim.station import camera_intrinsics


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory, sim_config):
    out = {}
    for kind in ("sepn", "flow", "sepn_ja"):
        data = SyntheticPairs(8, height=60, width=80)
        data.intrinsics = camera_intrinsics(sim_config)  # as if recorded by this station
        config = TrainConfig(model=ModelConfig(kind=kind, height=60, width=80), iterations=2,
                             batch_size=2, val_every=2, val_batches=1, checkpoint_every=2,
                             log_every=1, min_moving=10, threads=1)
        path = tmp_path_factory.mktemp(kind)
        train(config, data, SyntheticPairs(4, height=60, width=80, seed=1), path,
              progress=False)
        out[kind] = path / "best.pt"
    return out


@pytest.mark.parametrize("kind", ["sepn", "flow"])
def test_checkpoint_servos_in_the_loop(checkpoints, sim_config, kind):
    task = load_tasks()[0]
    result = run_task(sim_config, str(checkpoints[kind]), "gn", task,
                      servo_overrides={"max_steps": 3})
    assert result["iterations"] >= 1 and len(result["final_joint_error_deg"]) == 7
    assert result["stop_reason"]  # an untrained model stops for a reason, it never hangs


def test_controlled_joints_follow_what_the_checkpoint_holds(checkpoints, sim_config):
    """All seven joints for a +JA model, top six without, whatever the file is called."""
    from sepn_drake.control.closed_loop import servo_config_for

    assert "_ja" not in checkpoints["sepn_ja"].name  # best.pt
    assert servo_config_for(str(checkpoints["sepn_ja"]), "gn").controlled_joints == \
        list(range(7))
    assert servo_config_for(str(checkpoints["sepn"]), "gn").controlled_joints == \
        list(range(6))
    assert servo_config_for("oracle", "gn").controlled_joints == list(range(7))
    # The target frame holds the joints the servo cannot move at their start values.
    task = load_tasks()[0]
    six = run_task(sim_config, str(checkpoints["sepn"]), "gn", task,
                   servo_overrides={"max_steps": 1})
    assert six["target_positions"][:6] == pytest.approx(list(task.goal[:6]), abs=1e-6)
    assert six["target_positions"][6] == pytest.approx(task.start[6], abs=1e-6)
    seven = run_task(sim_config, str(checkpoints["sepn_ja"]), "gn", task,
                     servo_overrides={"max_steps": 1})
    assert seven["target_positions"] == pytest.approx(list(task.goal), abs=1e-6)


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
    from sepn_drake.learning.training import export_checkpoint, load_checkpoint

    exported = export_checkpoint(checkpoints["sepn"], tmp_path / "shipped.pt")
    assert exported.stat().st_size < checkpoints["sepn"].stat().st_size
    assert "optimizer" not in load_checkpoint(exported)
    result = run_task(sim_config, str(exported), "gn", load_tasks()[0],
                      servo_overrides={"max_steps": 2})
    assert result["iterations"] >= 1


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
            runs.append(run_task(sim_config, model, "gn", task, {"max_steps": 8}))
            assert torch.get_num_threads() == threads  # the caller's setting is restored
    finally:
        torch.set_num_threads(before)
    assert runs[0]["pose_errors"] == runs[1]["pose_errors"]
    assert runs[0]["joint_errors_deg"] == runs[1]["joint_errors_deg"]
    assert runs[0]["model_inputs"] == "depth"
