"""The goal-relative estimator: its pairs (real renders), targets, training with exact
resume, its checkpoint, and the goal it gives the servo."""

import numpy as np
import pytest
import torch

from sepn_drake.config import DIAGRAMS_DIR
from sepn_drake.control.servo_models import GoalRelativeGoal
from sepn_drake.data import goal_pairs
from sepn_drake.learning import goal_relative as gr
from sepn_drake.learning.checkpoints import CheckpointError


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    """Two chunks of two goals, three renders near each, from the clean station."""
    out = tmp_path_factory.mktemp("pairs")
    goal_pairs.collect(str(DIAGRAMS_DIR / "sim.yaml"), str(out), goals=4, per_goal=3, seed=3,
                       chunk=2)
    return out


def test_pairs_are_renders_near_their_goal_with_w2_held(pairs):
    d = goal_pairs.load_pairs(pairs)
    assert d["z"].shape == (4, 3, 60, 80) and d["poses"].shape == (4, 3, 7, 3, 4)
    offsets = np.degrees(d["q"] - d["q_goal"][:, None])
    assert np.abs(offsets[..., 6]).max() <= goal_pairs.W2_DRIFT_DEG + 1e-4  # w2 held
    assert np.abs(offsets[..., :6]).max() <= max(w for _, w in goal_pairs.OFFSET_MIX) + 1e-3
    # A move of the arm changes the image (the renders are not copies of the goal).
    assert np.abs(d["z"] - d["z_goal"][:, None]).max() > 1e-3


def test_a_collection_resumes_and_is_deterministic(pairs, tmp_path):
    first = goal_pairs.chunk_path(pairs, 0).read_bytes()
    goal_pairs.collect(str(DIAGRAMS_DIR / "sim.yaml"), str(tmp_path), goals=2, per_goal=3,
                       seed=3, chunk=2)
    assert goal_pairs.chunk_path(tmp_path, 0).read_bytes() == first
    with pytest.raises(FileNotFoundError, match="lacks 1 of its first 2 chunks"):
        goal_pairs.load_pairs(tmp_path, chunks=2)


def test_swapping_the_images_negates_the_targets(pairs):
    sampler = gr.PairSampler([goal_pairs.load_pairs(pairs)])
    g, a, b = torch.tensor([0, 1, 3]), torch.tensor([1, 2, 0]), torch.tensor([0, 3, 2])
    _, _, forward = sampler.batch(g, a, b)
    _, _, backward = sampler.batch(g, b, a)
    torch.testing.assert_close(forward, -backward, atol=1e-4, rtol=1e-4)
    _, _, same = sampler.batch(g, a, a)
    assert same.abs().max() < 1e-3


def test_training_resumes_exactly_and_writes_a_self_describing_checkpoint(pairs, tmp_path):
    settings = gr.TrainSettings(iterations=4, batch=4, threads=1, log_every=2)
    straight = gr.load_goal_relative(gr.train([str(pairs)], [str(pairs)], str(tmp_path / "a"),
                                              settings))
    # A run cut off after its last.pt at iteration 2 goes on from there.
    gr.train([str(pairs)], [str(pairs)], str(tmp_path / "b"), settings, stop_after=2)
    assert not (tmp_path / "b" / "goal_relative.pt").exists()
    resumed = gr.load_goal_relative(gr.train([str(pairs)], [str(pairs)], str(tmp_path / "b"),
                                             settings))
    for key, value in straight[0].state_dict().items():
        assert torch.equal(value, resumed[0].state_dict()[key]), key
    checkpoint = straight[1]
    assert checkpoint["privileged_labels"] == gr.PRIVILEGED
    assert checkpoint["train_settings"]["iterations"] == 4 and checkpoint["log"]


def test_an_sepn_checkpoint_is_not_an_estimator():
    from sepn_drake.config import MODELS_DIR

    with pytest.raises(CheckpointError, match="not a goal_relative estimator"):
        gr.load_goal_relative(MODELS_DIR / "checkpoints" / "sepn_cpu_60x80.pt")


def constant_estimator(dq_deg: float, dr_deg: float) -> GoalRelativeGoal:
    """A real estimator whose last layer gives every link a rotation of dr_deg about the
    camera's z axis, no translation, and joint offsets of dq_deg."""
    net = gr.GoalRelativeNet(gr.EstimatorConfig())
    last = net.head[-1]
    with torch.no_grad():
        last.weight.zero_()
        bias = torch.zeros(gr.OUTPUTS)
        bias[5:gr.LINKS * 6:6] = dr_deg
        bias[gr.LINKS * 6:] = dq_deg
        last.bias.copy_(bias)
    return GoalRelativeGoal(net, near_deg=2.0, far_deg=4.0, links=6)


def test_the_goal_is_the_estimate_near_and_the_goal_image_far():
    rng = np.random.default_rng(0)
    # The background's channel, then s0..w2's.
    poses = np.concatenate([np.tile(np.eye(3), (8, 1, 1)), rng.normal(size=(8, 3, 1))], axis=2)
    goal_image_poses = poses + 0.1
    cloud = np.ones((3, 60, 80), np.float32)
    near, share = constant_estimator(1.0, 0.5)(cloud, cloud, poses, goal_image_poses)
    assert share == 1.0
    angle = np.radians(0.5)
    Rz = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                   [0, 0, 1]])
    np.testing.assert_allclose(near[0], poses[0], atol=1e-6)  # the background stays
    np.testing.assert_allclose(near[1:7, :, :3], np.tile(Rz, (6, 1, 1)), atol=1e-6)
    np.testing.assert_allclose(near[1:7, :, 3], poses[1:7, :, 3], atol=1e-6)
    # w2's link turns with w1's about w1's origin.
    np.testing.assert_allclose(near[7, :, 3], poses[6, :, 3] + Rz @ (poses[7, :, 3]
                                                                    - poses[6, :, 3]), atol=1e-6)
    far, share = constant_estimator(5.0, 0.5)(cloud, cloud, poses, goal_image_poses)
    assert share == 0.0 and np.allclose(far, goal_image_poses)
    _, share = constant_estimator(3.0, 0.5)(cloud, cloud, poses, goal_image_poses)
    assert share == pytest.approx(0.5)
    # Only s0..e1 take the estimate: w0's, w1's and w2's links keep the goal image's poses.
    estimator = constant_estimator(1.0, 0.5)
    estimator.links = 4
    part, _ = estimator(cloud, cloud, poses, goal_image_poses)
    np.testing.assert_allclose(part[:5], near[:5], atol=1e-6)
    np.testing.assert_allclose(part[5:], goal_image_poses[5:], atol=1e-6)
