"""The pose filter between encoder and controller, and the goal from several noisy frames."""

import copy

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from scipy.spatial.transform import Rotation

from sepn_drake.config import DIAGRAMS_DIR, MODELS_DIR, load_station_config
from sepn_drake.control import closed_loop
from sepn_drake.control.encoder import PoseFilter, average_poses, project_rotations
from sepn_drake.task_set import load_tasks

SHIPPED = MODELS_DIR / "checkpoints" / "sepn_cpu_60x80.pt"


class ShiftTransition:
    """Moves every pose by command[0] metres along x per period."""

    num_poses = 2

    def predict(self, poses, command):
        moved = np.array(poses, np.float64, copy=True)
        moved[:, 0, 3] += command[0]
        return moved


def _poses(x):
    P = np.zeros((2, 3, 4))
    P[:, :, :3] = np.eye(3)
    P[:, 0, 3] = x
    return P


def test_filter_fuses_the_encoded_poses_with_the_prediction():
    system = PoseFilter(ShiftTransition(), rate_hz=10.0, gain=0.25)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    system.GetInputPort("poses").FixValue(context, _poses(1.0))
    system.GetInputPort("joint_velocities").FixValue(context, np.array([0.2, 0, 0, 0, 0, 0, 0]))
    out = system.GetOutputPort("poses")
    np.testing.assert_allclose(out.Eval(context), _poses(1.0))  # nothing fused yet
    simulator.AdvanceTo(0.05)  # the update at t = 0 stored 1.0
    system.GetInputPort("poses").FixValue(context, _poses(2.0))
    # 0.25 x 2.0 (encoded) + 0.75 x (1.0 + 0.2) (predicted)
    np.testing.assert_allclose(out.Eval(context), _poses(0.25 * 2.0 + 0.75 * 1.2), atol=1e-6)
    system.GetInputPort("poses").FixValue(context, np.full((2, 3, 4), np.nan))
    assert np.isnan(out.Eval(context)).all()  # a bad frame passes through, for the stop
    with pytest.raises(ValueError, match="gain"):
        PoseFilter(ShiftTransition(), 10.0, 0.0)


def test_averaged_poses_stay_rotations():
    R = Rotation.random(5, random_state=1).as_matrix()
    P = np.concatenate([R, np.zeros((5, 3, 1))], axis=-1)
    noisy = P[None] + np.random.default_rng(0).normal(0, 0.01, (4, 5, 3, 4))
    mean = average_poses(noisy)
    for r in mean[:, :, :3]:
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(project_rotations(P), P, atol=1e-12)
    assert np.abs(mean - P).max() < 0.03


@pytest.fixture(scope="module")
def noisy_config():
    return load_station_config(DIAGRAMS_DIR / "noisy.yaml")


def test_filtered_servo_runs_in_the_loop(noisy_config):
    task = load_tasks(DIAGRAMS_DIR / "tasks_dev_seed8.yaml")[0]
    built = []
    result = closed_loop.run_task(noisy_config, str(SHIPPED), "gn", task,
                                  {"pose_filter": True, "stop.max_steps": 3},
                                  on_built=built.append)
    assert built[0].HasSubsystemNamed("pose_filter")
    assert 1 <= result["iterations"] <= 4 and np.isfinite(result["pose_errors"]).all()
    with pytest.raises(ValueError, match="oracle"):
        closed_loop.run_task(noisy_config, "oracle", "gn", task, {"pose_filter": True})


def test_goal_from_several_noisy_frames_averages_their_noise(noisy_config):
    """Each goal frame has its own sensor noise; their mean is a steadier goal."""
    model = closed_loop.load_servo_model(str(SHIPPED), noisy_config)
    config = closed_loop.servo_config_for(model, "gn")
    loop = closed_loop.build_servo_diagram(noisy_config, model, config, noise_seed=5)
    task = load_tasks(DIAGRAMS_DIR / "tasks_dev_seed8.yaml")[0]
    goals = {}
    for frames in (1, 2, 4):
        context = loop.diagram.CreateDefaultContext()
        closed_loop._fix_goal(loop, context, np.asarray(task.goal), task.start, frames)
        goals[frames] = loop.goal_input.Eval(context).copy()
        assert context.get_time() == 0.0
    assert np.abs(goals[2] - goals[1]).max() > 1e-6  # another frame, other noise
    clean_config = copy.deepcopy(noisy_config)
    clean_config.noise.enabled = False
    clean = closed_loop.build_servo_diagram(clean_config, model, config)
    context = clean.diagram.CreateDefaultContext()
    closed_loop._fix_goal(clean, context, np.asarray(task.goal), task.start)
    truth = clean.goal_input.Eval(context)
    # The camera is not jittered here: only the depth noise differs from the clean goal.
    assert np.abs(goals[4] - truth).mean() < np.abs(goals[1] - truth).mean()
