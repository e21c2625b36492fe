import math

import pytest
import torch

from sepn_drake.learning import losses
from sepn_drake.learning.losses import (
    flow_error,
    flow_error_terms,
    has_depth,
    normalized_3d_loss,
    pose_consistency_loss,
)
from sepn_drake.sim import se3_torch


def test_3d_loss_by_hand():
    # One pair, 1x3 pixels: a moving pixel, a static one, and an invisible moving one.
    true = torch.zeros(1, 3, 1, 3)
    true[0, 0, 0, 0] = 0.01  # 1 cm along x
    true[0, 0, 0, 2] = 0.02
    pred = torch.zeros(1, 3, 1, 3)
    pred[0, 0, 0, 0] = 0.008  # 2 mm short
    pred[0, 1, 0, 1] = 0.001  # 1 mm of spurious motion on the static pixel
    pred[0, 2, 0, 2] = 5.0  # wildly wrong, but not visible
    visible = torch.tensor([[[True, True, False]]])
    loss = normalized_3d_loss(pred, true, visible, min_moving=1)
    expected = (0.002**2 / (0.5 * 0.01 + 1e-3) + 0.001**2 / 1e-3) / 1  # N = 1 moving visible
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    # With the default minimum of 100 moving points, N is 100.
    assert normalized_3d_loss(pred, true, visible).item() == pytest.approx(expected / 100, rel=1e-5)
    assert normalized_3d_loss(true, true, visible).item() == 0.0


def test_3d_loss_treats_small_and_large_motions_alike():
    # Scale invariance: the same relative error on a 10x larger motion costs about the same.
    visible = torch.ones(1, 8, 8, dtype=torch.bool)
    small = torch.full((1, 3, 8, 8), 0.005)
    large = 10 * small
    a = normalized_3d_loss(1.1 * small, small, visible, beta=1e-9, min_moving=1)
    b = normalized_3d_loss(1.1 * large, large, visible, beta=1e-9, min_moving=1)
    assert a.item() == pytest.approx(b.item() / 10, rel=1e-4)  # err^2/|f| scales with |f|
    # Dividing by the moving count: a scene with twice the moving area, same per-point error.
    half = small.clone()
    half[..., 4:] = 0
    c = normalized_3d_loss(1.1 * half, half, visible, beta=1e-9, min_moving=1)
    assert c.item() == pytest.approx(a.item(), rel=1e-4)


def test_3d_loss_averages_over_batch():
    torch.manual_seed(0)
    true = torch.randn(2, 3, 12, 12) * 0.01
    pred = torch.randn(2, 3, 12, 12) * 0.01
    visible = torch.rand(2, 12, 12) > 0.2
    both = normalized_3d_loss(pred, true, visible)
    each = [normalized_3d_loss(pred[i:i + 1], true[i:i + 1], visible[i:i + 1]) for i in (0, 1)]
    assert both.item() == pytest.approx(sum(e.item() for e in each) / 2, rel=1e-5)


def test_pose_consistency_loss_and_its_gradients():
    torch.manual_seed(0)
    poses = se3_torch.pose_to_matrix(torch.randn(2, 8, 6)).requires_grad_(True)
    deltas = se3_torch.pose_to_matrix(0.1 * torch.randn(2, 8, 6)).requires_grad_(True)
    consistent = se3_torch.compose(deltas, poses).detach()
    assert pose_consistency_loss(poses, deltas, consistent).item() == pytest.approx(0, abs=1e-12)
    next_poses = (consistent + 0.1).requires_grad_(True)
    loss = pose_consistency_loss(poses, deltas, next_poses)
    assert loss.item() == pytest.approx(0.5 * 0.01, rel=1e-4)
    loss.backward()
    assert deltas.grad is None  # D is detached
    assert poses.grad.abs().sum() > 0 and next_poses.grad.abs().sum() > 0
    pose_consistency_loss(poses, deltas, next_poses, train_deltas=True).backward()
    assert deltas.grad.abs().sum() > 0  # ... unless the transition is trained by it too


def test_flow_error_ignores_pixels_without_depth():
    points = torch.ones(1, 3, 1, 4)
    points[0, 2, 0, 3] = 0.0  # no depth
    true = torch.zeros(1, 3, 1, 4)
    true[0, 0, 0, :2] = 0.01  # two moving pixels
    true[0, 0, 0, 3] = 0.05  # would move, but has no depth
    pred = true.clone()
    pred[0, 1, 0, 0] = 0.02  # 2 cm error -> 4 cm^2
    pred[0, 0, 0, 2] = 0.01  # 1 cm error on a static pixel -> 1 cm^2
    pred[0, :, 0, 3] = 9.0  # ignored
    valid = has_depth(points)
    err, n = flow_error_terms(pred, true, valid)
    assert err.item() == pytest.approx(5.0) and n.item() == 2
    assert flow_error(pred, true, valid).item() == pytest.approx(2.5)
    # The zero-flow predictor's error: (1 + 1) cm^2 over 2 moving pixels.
    assert flow_error(torch.zeros_like(true), true, valid).item() == pytest.approx(1.0)
    # Sub-millimetre motion does not count as moving.
    assert math.isnan(flow_error(pred, true * 0.05, valid).item())


def test_centroid_grounding_loss():
    from sepn_drake.learning.losses import centroid_grounding_loss

    points = torch.zeros(1, 3, 2, 2)
    points[0, 2] = 1.0  # all at depth 1
    points[0, 0] = torch.tensor([[0.0, 0.2], [0.4, 0.6]])
    masks = torch.zeros(1, 3, 2, 2)
    masks[0, 0, 0, :] = 1  # part 0: x 0, 0.2 -> centroid x 0.1
    masks[0, 1, 1, :] = 1  # part 1: x 0.4, 0.6 -> centroid x 0.5; part 2 empty
    masks.requires_grad_(True)
    poses = torch.eye(3, 4).repeat(1, 3, 1, 1)
    poses[0, 0, :, 3] = torch.tensor([0.1, 0.0, 1.0])
    poses[0, 1, :, 3] = torch.tensor([0.5, 0.0, 1.0])
    poses[0, 2, :, 3] = torch.tensor([9.0, 9.0, 9.0])  # empty part: ignored
    assert centroid_grounding_loss(poses, masks, points).item() == pytest.approx(0, abs=1e-12)
    poses[0, 1, 0, 3] += 0.2
    poses.requires_grad_(True)
    loss = centroid_grounding_loss(poses, masks, points)
    assert loss.item() == pytest.approx(0.04 / 2, rel=1e-5)
    loss.backward()
    assert poses.grad[0, 1, 0, 3] > 0 and masks.grad is None  # the centroid is detached


def test_link_pose_loss_is_zero_at_the_truth_and_grows_with_rotation_and_translation():
    torch.manual_seed(0)
    links = se3_torch.to_homogeneous(se3_torch.pose_to_matrix(torch.randn(2, 7, 6)))
    background = se3_torch.pose_to_matrix(torch.randn(2, 1, 6))
    poses = torch.cat([background, links[:, :, :3]], dim=1)  # (2, 8, 3, 4)
    assert losses.link_pose_loss(poses, links).item() < 1e-10
    moved = poses.clone()
    moved[:, 3, :, 3] += 0.01  # 1 cm along x, y and z on one link, in units of 0.1 m
    assert losses.link_pose_loss(moved, links).item() == pytest.approx(0.03 / 7, rel=1e-4)
    turned = poses.clone()
    turned[:, 5, :, :3] = se3_torch.axis_angle_to_rotation(
        torch.tensor([0.0, 0.0, 0.1])) @ poses[:, 5, :, :3]
    # chordal distance of a 0.1 rad turn: 4 (1 - cos 0.1)
    expected = 4 * (1 - math.cos(0.1)) / 7
    assert losses.link_pose_loss(turned, links).item() == pytest.approx(expected, rel=1e-3)
    # the background channel is free
    other = poses.clone()
    other[:, 0] = se3_torch.pose_to_matrix(torch.randn(2, 6))
    assert losses.link_pose_loss(other, links).item() < 1e-10
    with pytest.raises(ValueError, match="pose channels"):
        losses.link_pose_loss(poses[:, :5], links)


def test_mask_label_loss_is_small_for_the_true_parts_and_refuses_too_few_channels():
    parts = torch.randint(0, 8, (2, 6, 5))
    points = torch.ones(2, 3, 6, 5)
    points[:, 2, 0] = 0  # a row without depth is ignored
    right = torch.nn.functional.one_hot(parts, 8).permute(0, 3, 1, 2).float() * 0.93 + 0.01
    uniform = torch.full((2, 8, 6, 5), 1 / 8)
    assert losses.mask_label_loss(right, parts, points).item() == pytest.approx(-math.log(0.94))
    assert losses.mask_label_loss(uniform, parts, points).item() == pytest.approx(math.log(8))
    with pytest.raises(ValueError, match="mask channels"):
        losses.mask_label_loss(uniform[:, :4], parts.clamp_min(5), points)


def _chain(batch, seed=0):
    """(B, 7, 4, 4) random link poses and the (B, 8, 3, 4) pose channels equal to them."""
    g = torch.Generator().manual_seed(seed)
    R = se3_torch.axis_angle_to_rotation(torch.randn(batch, 7, 3, generator=g))
    T = torch.cat([R, torch.randn(batch, 7, 3, 1, generator=g)], -1)
    links = se3_torch.to_homogeneous(T)
    return links, torch.cat([torch.zeros(batch, 1, 3, 4), T], 1)


def test_relative_link_loss_counts_each_joint_once():
    links, poses = _chain(5)
    assert losses.relative_link_loss(poses, links).item() < 1e-10
    # The whole chain turned together: every camera-frame rotation is wrong, no joint is.
    turn = se3_torch.axis_angle_to_rotation(torch.tensor([0.0, 0.0, 0.3]))
    turned = poses.clone()
    turned[:, 1:, :, :3] = turn @ poses[:, 1:, :, :3]
    assert losses.relative_link_loss(turned, links).item() < 1e-10
    assert losses.link_pose_loss(turned, links).item() > 1e-2
    # w0's link (channel 5) turned alone about its parent: w0 and w1's relative rotations.
    folded = poses.clone()
    folded[:, 5, :, :3] = poses[:, 5, :, :3] @ turn
    assert losses.relative_link_loss(folded, links).item() > 1e-2


def test_link_metric_loss_penalises_a_folded_joint_only():
    links, poses = _chain(8, seed=1)
    assert losses.link_metric_loss(poses, links, 0.8).item() == 0.0
    finer = poses.clone()  # translations do not enter it
    finer[:, 1:, :, 3] *= 2
    assert losses.link_metric_loss(finer, links, 0.8).item() == 0.0
    folded = poses.clone()  # channel 5 keeps channel 4's rotation: w0 folded flat
    folded[:, 5, :, :3] = poses[:, 4, :, :3]
    folded.requires_grad_(True)
    loss = losses.link_metric_loss(folded, links, 0.8)
    assert loss.item() > 1e-3
    loss.backward()
    assert torch.isfinite(folded.grad).all() and folded.grad[:, 5].abs().sum() > 0
