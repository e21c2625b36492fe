"""Pose resolution near goals: the measure, its use in choosing best.pt, the difference loss."""

import csv

import numpy as np
import pytest
import torch
from synthetic_data import SyntheticPairs

from sepn_drake.learning import losses, training
from sepn_drake.learning.models import ModelConfig
from sepn_drake.learning.pose_resolution import render_near_goals, resolution_of_poses
from sepn_drake.learning.train_config import TrainConfig
from sepn_drake.learning.training import train


def test_linear_poses_resolve_every_joint_and_noise_blurs_them(rng):
    dq = np.radians(rng.uniform(-1, 1, (3, 32, 6)))
    J = rng.normal(size=(6, 40))
    exact = np.concatenate([np.zeros((3, 1, 40)), dq @ J], axis=1)
    result = resolution_of_poses(dq, exact)
    assert result["linear_share"] == pytest.approx(1.0)
    assert result["worst_rms_deg"] < 1e-6
    # Noise along joint 4's direction blurs joint 4 most.
    noisy = exact + 0.02 * rng.normal(size=(3, 33, 1)) * J[4] / np.linalg.norm(J[4])
    blurred = resolution_of_poses(dq, noisy)
    assert blurred["linear_share"] < 1.0
    assert np.argmax(blurred["rms_deg"]) == 4 and blurred["rms_deg"][4] > 0.05


def test_too_few_samples_are_refused(sim_config):
    with pytest.raises(ValueError, match="samples must be at least 16"):
        render_near_goals(sim_config, [sim_config.arm.initial_positions], samples=8)


def test_true_link_poses_resolve_the_joints_near_a_goal(sim_config):
    renders = render_near_goals(sim_config, [sim_config.arm.initial_positions], samples=16)
    assert renders["points"].shape == (1, 17, 3, 60, 80)
    assert np.abs(np.degrees(renders["dq"])).max() <= 1.0
    poses = renders["true_poses"].reshape(1, 17, -1)
    result = resolution_of_poses(renders["dq"], poses)
    assert result["linear_share"] > 0.999 and result["worst_rms_deg"] < 0.05


def test_best_checkpoint_is_chosen_by_pose_resolution(tmp_path, monkeypatch, rng):
    """With select_by: pose_resolution, best.pt is the validation with the lowest mean RMS
    (on renders made once), and val_log.csv records it."""
    renders = {"dq": np.radians(rng.uniform(-1, 1, (2, 16, 6))),
               "points": SyntheticPairs(1).items[0]["points"].numpy()[None, None]
               .repeat(2, 0).repeat(17, 1),
               "joint_angles": np.zeros((2, 17, 7), np.float32)}
    renders["points"] = renders["points"] + rng.normal(0, 1e-3, renders["points"].shape) \
        .astype(np.float32) * (renders["points"][:, :, 2:] > 0)
    calls = []
    monkeypatch.setattr(training, "_resolution_renders",
                        lambda config, data: calls.append(1) or renders)
    config = TrainConfig(model=ModelConfig(kind="sepn", height=32, width=32), iterations=6,
                         batch_size=4, learning_rate=1e-3, val_every=2, val_batches=2,
                         checkpoint_every=2, log_every=1, min_moving=10, threads=1,
                         select_by="pose_resolution", link_pose_weight=1.0,
                         pose_difference_weight=1.0)
    train(config, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path, progress=False)
    assert len(calls) == 1  # rendered once
    with open(tmp_path / "val_log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    scores = [float(r["pose_resolution_deg"]) for r in rows]
    best = torch.load(tmp_path / "best.pt", weights_only=True)
    assert best["best_val_loss"] == pytest.approx(min(scores))
    assert best["iteration"] == int(rows[int(np.argmin(scores))]["iteration"])
    # select_from: no best.pt before it.
    config.select_from, config.iterations = 6, 6
    train(config, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path / "late",
          progress=False)
    assert torch.load(tmp_path / "late" / "best.pt", weights_only=True)["iteration"] == 6
    with open(tmp_path / "train_log.csv", newline="") as f:
        assert float(next(csv.DictReader(f))["loss_diff"]) > 0


def test_select_by_is_checked():
    with pytest.raises(ValueError, match="select_by"):
        TrainConfig(select_by="flow").validate()
    with pytest.raises(ValueError, match="needs a model with poses"):
        TrainConfig(model=ModelConfig(kind="flow"), select_by="pose_resolution").validate()


def test_pose_difference_loss_is_zero_for_the_truth_and_sees_a_change():
    X = torch.eye(4).repeat(2, 7, 1, 1)
    X2 = X.clone()
    X2[:, 3, 0, 3] += 0.01
    P = torch.cat([torch.eye(4)[None, None, :3].repeat(2, 1, 1, 1), X[:, :, :3]], dim=1)
    P2 = torch.cat([torch.eye(4)[None, None, :3].repeat(2, 1, 1, 1), X2[:, :, :3]], dim=1)
    assert losses.pose_difference_loss(P, P2, X, X2).item() == pytest.approx(0.0, abs=1e-12)
    assert losses.pose_difference_loss(P, P, X, X2).item() > 0
