"""The servo's state-dependent pose metric (issue 33): the bank's file, the lookup, and the
controller's residual with the metric off and on."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from sepn_drake.control.controller import PoseController, PoseMPC
from sepn_drake.control.servo_config import ServoConfig, apply_overrides
from sepn_drake.control.servo_models import PoseMetric, WeightedResidual, mean_whitening
from sepn_drake.experiments.closed_loop import ServoModel, _pose_metric
from sepn_drake.experiments.servo_metric import save_bank, whitening
from sepn_drake.learning.pose_resolution import local_fit, recover

K, M = 2, 24  # two poses' 3x4 entries


def _bank(rng, entries=5):
    keys = rng.normal(size=(entries, M))
    covs = []
    for _ in range(entries):
        A = rng.normal(size=(M, 8))
        covs.append(A @ A.T)
    Ws = np.array([whitening(c, 1e-3) for c in covs])
    return keys, Ws, np.array(covs)


def test_bank_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    keys, Ws, covs = _bank(rng)
    info = {"checkpoint": "x.pt", "checkpoint_sha256": "ab" * 32, "seed": 7, "shrink": 1e-3}
    save_bank(tmp_path / "bank.npz", keys, Ws, covs, np.zeros((5, 7)), info)
    metric = PoseMetric.load(tmp_path / "bank.npz", neighbours=2)
    np.testing.assert_allclose(metric.keys, keys.astype(np.float32))
    np.testing.assert_allclose(metric.whitening, Ws.astype(np.float32))
    assert metric.info == info and metric.neighbours == 2


def test_whitening_whitens_the_shrunk_covariance():
    rng = np.random.default_rng(1)
    _, _, covs = _bank(rng, 1)
    W = whitening(covs[0], 1e-3)
    shrunk = covs[0] + 1e-3 * np.trace(covs[0]) * np.eye(M)
    np.testing.assert_allclose(W @ shrunk @ W, np.eye(M), atol=1e-8)
    np.testing.assert_allclose(W, W.T)


def test_lookup_picks_the_nearest_entries():
    rng = np.random.default_rng(2)
    keys, Ws, _ = _bank(rng, 6)
    goal = keys[4] + 1e-3 * rng.normal(size=M)
    assert PoseMetric(keys, Ws, 1).nearest(goal.reshape(K, 3, 4)).tolist() == [4]
    near = np.argsort(np.linalg.norm(keys - goal, axis=1))[:3]
    metric = PoseMetric(keys, Ws, 3)
    assert metric.nearest(goal).tolist() == near.tolist()
    W = metric.lookup(goal)
    np.testing.assert_allclose(W, mean_whitening(Ws[near]))
    np.testing.assert_allclose(np.sum(W * W), M)  # the metric reshapes, not rescales
    # One neighbour: that entry's own whitening, rescaled.
    W1 = PoseMetric(keys, Ws, 1).lookup(goal)
    np.testing.assert_allclose(W1, Ws[4] * np.sqrt(M / np.sum(Ws[4] ** 2)), rtol=1e-10)


def test_weighted_recovery_beats_plain_under_correlated_noise():
    rng = np.random.default_rng(3)
    J = rng.normal(size=(3, M))
    A = rng.normal(size=(M, 4))
    dq = rng.uniform(-1, 1, (400, 3))
    dp = dq @ J + rng.normal(size=(400, 4)) @ A.T + 1e-3 * rng.normal(size=(400, M))
    Jf, b, cov = local_fit(dq[:200], dp[:200])
    plain = recover(Jf, b, dp[200:]) - dq[200:]
    weighted = recover(Jf, b, dp[200:], whitening(cov, 1e-6)) - dq[200:]
    assert np.sqrt((weighted ** 2).mean()) < 0.2 * np.sqrt((plain ** 2).mean())


class _Transition:
    num_poses = K

    def residuals(self, poses, goal, joints):
        def r(U):
            return np.asarray(U, float) @ np.ones((len(joints), M)) + \
                (np.asarray(poses) - np.asarray(goal)).reshape(1, -1)

        r.horizon = 1.0
        return r


def _residuals(controller, poses, goal):
    context = controller.CreateDefaultContext()
    controller.GetInputPort("poses").FixValue(context, AbstractValue.Make(poses))
    controller.GetInputPort("goal_poses").FixValue(context, AbstractValue.Make(goal))
    return controller._residuals(context)


def test_metric_off_leaves_the_residual_untouched():
    config = ServoConfig()
    assert config.metric.bank == ""
    assert _pose_metric(ServoModel("models/x.pt", net=object()), config) is None
    rng = np.random.default_rng(4)
    poses, goal = rng.normal(size=(2, K, 3, 4))
    controller = PoseController(_Transition(), config)
    r = _residuals(controller, poses, goal)
    assert not isinstance(r, WeightedResidual)
    U = rng.normal(size=(7, 6))
    np.testing.assert_array_equal(r(U), _Transition().residuals(poses, goal, range(6))(U))


def test_weighted_run_residual_is_W_r():
    rng = np.random.default_rng(5)
    keys, Ws, _ = _bank(rng)
    metric = PoseMetric(keys, Ws, 2)
    poses, goal = rng.normal(size=(2, K, 3, 4))
    config = apply_overrides(ServoConfig(), {"metric.neighbours": 2})
    controller = PoseController(_Transition(), config, metric=metric)
    r = _residuals(controller, poses, goal)
    U = rng.normal(size=(7, 6))
    plain = _Transition().residuals(poses, goal, range(6))(U)
    W = metric.lookup(goal)
    np.testing.assert_allclose(r(U), plain @ W.T)
    assert r.horizon == 1.0 and not hasattr(r, "gradient")
    # PoseMPC: the same weighted residual inside its PoseProblem.
    transition = _Transition()
    transition.rollout = lambda poses, controls, periods=1.0: None
    problem = _residuals(PoseMPC(transition, config, metric=metric), poses, goal)
    np.testing.assert_allclose(problem(U), plain @ W.T)


def test_metric_settings_are_checked():
    with pytest.raises(ValueError, match="neighbours"):
        apply_overrides(ServoConfig(), {"metric.neighbours": 0}).validate()
    with pytest.raises(ValueError, match="neighbours"):
        PoseMetric(np.zeros((2, M)), np.zeros((2, M, M)), 3)
