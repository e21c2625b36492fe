"""Why a servo run failed (issue 27's classes) and the original authors' test."""

import numpy as np
import pytest

from sepn_drake.config import DIAGRAMS_DIR, MODELS_DIR
from sepn_drake.experiments import sweep
from sepn_drake.experiments.closed_loop import failure_class, run_task, success_original
from sepn_drake.task_set import load_tasks

SIX = list(range(6))


def _record(final, success=None, stop=1.0, probe=0.5, joints=SIX):
    final = np.asarray(final, float)
    if success is None:
        success = bool(np.all(final[joints] < 1.5))
    return {"success": success, "final_joint_error_deg": final.tolist(),
            "controlled_joints": joints, "pose_error_stop": stop, "pose_error_probe": probe}


@pytest.mark.parametrize("final, stop, probe, expected", [
    ([0.2] * 6 + [30], 1e-4, 0.5, ""),  # w2 is not controlled: a success
    ([0.2, 0.3, 0.1, 0.2, 2.4, 0.9, 30], 0.1, 0.5, "near miss"),
    ([0.2, 0.3, 0.1, 0.2, 25.0, 4.0, 30], 0.1, 0.5, "blind (w0)"),  # as close as the probe
    ([0.2, 0.3, 0.1, 0.2, 25.0, 4.0, 30], 0.9, 0.5, "stopped early"),
    ([0.2, 0.3, 0.1, 0.2, 25.0, 4.0, 30], float("nan"), float("nan"), "stopped early"),
    ([8.0, 0.3, 0.1, 0.2, 2.0, 1.0, 0], 0.1, 0.5, "blind (s0)"),
])
def test_failure_classes(final, stop, probe, expected):
    assert failure_class(_record(final, stop=stop, probe=probe)) == expected


def test_a_run_through_a_keepout_box_is_its_own_class():
    assert failure_class(_record([0.2] * 7, success=False)) == "keep-out"


def test_the_original_test_allows_3_degrees_at_the_wrist():
    assert success_original([1.4, 1.4, 1.4, 1.4, 2.9, 2.9, 40.0])
    assert not success_original([1.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert not success_original([0.0, 0.0, 0.0, 0.0, 3.1, 0.0, 0.0])


def test_summary_counts_the_classes():
    records = [dict(_record(f, stop=s), failure=failure_class(_record(f, stop=s)),
                    success_original=success_original(f), model="m", method="gn",
                    iterations=10, final_mean_error_deg=1.0)
               for f, s in (([0.1] * 7, 1.0), ([0.1] * 4 + [2.0, 0.1, 0.0], 1.0),
                            ([0.1] * 4 + [20.0, 0.1, 0.0], 0.1),
                            ([0.1] * 4 + [20.0, 0.1, 0.0], 2.0))]
    assert sweep.failure_counts(records) == {"near miss": 1, "blind": 1, "stopped early": 1,
                                             "keep-out": 0}
    line = sweep.summary_markdown(records).splitlines()[-1]
    assert "| m | gn | 1/4 | 2/4 | 1 / 1 (w0) / 1 |" in line


def test_a_real_run_records_the_pose_errors_behind_its_class(sim_config):
    task = load_tasks(DIAGRAMS_DIR / "tasks.yaml")[0]
    model = str(MODELS_DIR / "checkpoints" / "table1_sensor" / "sepn.pt")
    # The pose step alone (the finisher would take over from where it stops).
    result = run_task(sim_config, model, "gn", task, servo_overrides={
        "stop.max_steps": 8, "own_moves.enabled": False})
    assert not result["success"] and result["stop_reason"].startswith("max")
    # eight steps from ~30 degrees away: far, and rated far by the encoder
    assert 0 < result["pose_error_probe"] < result["pose_error_stop"]
    assert result["failure"] == "stopped early"
    assert result["success_original"] is False


def test_depth_only_pose_nets_servo_with_the_monitor_off(sim_config):
    from sepn_drake.control.servo_config import ServoConfig
    from sepn_drake.experiments.closed_loop import load_servo_model, servo_config_for

    checkpoints = MODELS_DIR / "checkpoints" / "table1_sensor"
    depth = load_servo_model(str(checkpoints / "sepn.pt"), sim_config)
    with_ja = load_servo_model(str(checkpoints / "sepn_ja.pt"), sim_config)
    assert servo_config_for(depth, "gn").monitor.window == 0
    assert servo_config_for(depth, "gn", {"monitor.window": 10}).monitor.window == 10
    assert servo_config_for(with_ja, "gn").monitor.window == ServoConfig().monitor.window > 0
    assert servo_config_for(load_servo_model("oracle", sim_config), "gn").monitor.window > 0
