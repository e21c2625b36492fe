"""The goal-relative estimator in a closed loop: the encoder reads the goal image on its
own port and the controller steers to the goal it gives; off, the loop is as before."""

import numpy as np
import pytest

from sepn_drake.config import DIAGRAMS_DIR, MODELS_DIR, load_station_config
from sepn_drake.data import goal_pairs
from sepn_drake.experiments import closed_loop
from sepn_drake.learning import goal_relative as gr
from sepn_drake.task_set import load_tasks

DEPTH_ONLY = str(MODELS_DIR / "checkpoints" / "wrist" / "sepn_relative100.pt")


@pytest.fixture(scope="module")
def estimator(tmp_path_factory):
    """A real (barely trained) estimator checkpoint."""
    out = tmp_path_factory.mktemp("estimator")
    goal_pairs.collect(str(DIAGRAMS_DIR / "sim.yaml"), str(out / "pairs"), goals=2, per_goal=3,
                       seed=4, chunk=2)
    return str(gr.train([str(out / "pairs")], [], str(out / "run"),
                        gr.TrainSettings(iterations=2, batch=4, threads=1, log_every=2)))


def test_the_servo_reads_the_goal_image_through_the_estimator(estimator):
    config = load_station_config(DIAGRAMS_DIR / "sim.yaml")
    model = closed_loop.load_servo_model(DEPTH_ONLY, config)
    servo = closed_loop.servo_config_for(model, "gn", {"goal_relative.checkpoint": estimator})
    loop = closed_loop.build_servo_diagram(config, model, servo)
    # The diagram's goal is the goal image (a point cloud), fixed on the encoder's port.
    assert loop.goal_input.get_name() == "servo.goal_point_cloud"
    encoder = loop.diagram.GetSubsystemByName("encoder")
    assert encoder.HasOutputPort("goal_poses") and encoder.HasOutputPort("goal_relative_share")
    task = load_tasks(DIAGRAMS_DIR / "tasks_seed7.yaml")[0]
    record = closed_loop.run_task(config, DEPTH_ONLY, "gn", task,
                                  {"goal_relative.checkpoint": estimator, "stop.max_steps": 3})
    assert record["iterations"] >= 1 and np.isfinite(record["pose_error_stop"])
    assert np.isfinite(record["pose_error_probe"])


def test_off_the_goal_is_the_goal_images_poses():
    """With neither the estimator nor the finisher (own_moves), the goal is poses."""
    config = load_station_config(DIAGRAMS_DIR / "sim.yaml")
    model = closed_loop.load_servo_model(DEPTH_ONLY, config)
    loop = closed_loop.build_servo_diagram(config, model, closed_loop.servo_config_for(
        model, "gn", {"own_moves.enabled": False}))
    assert loop.goal_input.get_name() == "servo.goal_poses"
    assert not loop.diagram.GetSubsystemByName("encoder").HasInputPort("goal_point_cloud")


def test_an_estimator_is_refused_where_it_cannot_serve(estimator):
    """The oracle and a +JA net: refused by name before anything runs."""
    from sepn_drake.learning.checkpoints import CheckpointMismatch

    config = load_station_config(DIAGRAMS_DIR / "sim.yaml")
    for name in ("oracle", str(MODELS_DIR / "checkpoints" / "sepn_ja_cpu_60x80.pt")):
        model = closed_loop.load_servo_model(name, config)
        servo = closed_loop.servo_config_for(model, "gn", {"goal_relative.checkpoint": estimator})
        with pytest.raises(CheckpointMismatch, match="goal_relative.checkpoint"):
            closed_loop.build_servo_diagram(config, model, servo)


def test_a_bad_blend_is_refused():
    config = load_station_config(DIAGRAMS_DIR / "sim.yaml")
    model = closed_loop.load_servo_model(DEPTH_ONLY, config)
    with pytest.raises(ValueError, match="goal_relative.near_deg"):
        closed_loop.servo_config_for(model, "gn", {"goal_relative.near_deg": 5.0}).validate()
