import pytest
import torch

from sepn_drake.data.dataset import collate
from sepn_drake.learning.models import (
    KINDS,
    MaskSharpener,
    ModelConfig,
    build_model,
    set_iteration,
    transform_layer,
)
from sepn_drake.sim import se3_torch


def _batch(B, H, W, seed=0):
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(B, 3, H, W, generator=g) * 0.3 + torch.tensor([0, 0, 1.5])[:, None, None]
    return {"points": points,
            "next_points": points + 0.01 * torch.randn(B, 3, H, W, generator=g),
            "control": torch.randn(B, 7, generator=g),
            "joint_angles": torch.randn(B, 7, generator=g),
            "next_joint_angles": torch.randn(B, 7, generator=g)}


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("size", [(60, 80), (240, 320), (50, 70)])
def test_every_model_runs_at_any_size(kind, size):
    H, W = size
    torch.manual_seed(0)
    model = build_model(ModelConfig(kind=kind, height=H, width=W))
    batch = _batch(2, H, W)
    out = model(batch)
    assert out["flow"].shape == (2, 3, H, W)
    assert out["flow"].dtype == torch.float32
    if "masks" in out:
        assert out["masks"].shape == (2, 8, H, W)
        torch.testing.assert_close(out["masks"].sum(1), torch.ones(2, H, W))
        assert (out["masks"] >= 0).all()
        assert out["deltas"].shape == (2, 8, 3, 4)
    if kind.startswith("sepn"):
        assert out["poses"].shape == out["next_poses"].shape == (2, 8, 3, 4)
    # Poses and deltas start near the identity; flow starts small.
    if "deltas" in out:
        eye = torch.eye(3, 4).expand(2, 8, 3, 4)
        torch.testing.assert_close(out["deltas"], eye, atol=0.05, rtol=0)
    assert out["flow"].abs().mean() < 0.05
    out["flow"].square().sum().backward()
    grads = [p.grad for p in model.encoder.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)


@pytest.mark.parametrize("size", [(60, 80), (50, 70)])
def test_keypoint_pose_head_reads_where_the_points_are(size):
    """The soft-argmax keypoints are expected input points: moving the whole cloud moves
    them by as much, so the keypoint head sees positions, not only features."""
    H, W = size
    torch.manual_seed(0)
    model = build_model(ModelConfig(kind="sepn", pose_head="keypoints", height=H, width=W))
    model.eval()
    batch = _batch(2, H, W)
    out = model(batch)
    assert out["poses"].shape == (2, 8, 3, 4)
    features = model.encoder(batch["points"])
    kp = model.keypoints(features, batch["points"]).view(2, -1, 5)
    shift = torch.tensor([0.1, -0.2, 0.3])
    moved = model.keypoints(features, batch["points"] + shift[:, None, None]).view(2, -1, 5)
    torch.testing.assert_close(moved[..., :3] - kp[..., :3], shift.expand(2, 32, 3),
                               atol=1e-5, rtol=0)
    torch.testing.assert_close(moved[..., 3:], kp[..., 3:])
    assert kp[..., 3:].abs().max() <= 1.0
    # pixels without depth are left out of the expected points
    holes = batch["points"].clone()
    holes[:, :, :, : W // 2] = 0.0
    kp_holes = model.keypoints(features, holes).view(2, -1, 5)
    assert (kp_holes[..., 2] > 1.0).all()  # no pull towards the camera origin
    out["poses"].square().sum().backward()
    assert all(p.grad is not None for p in model.keypoints.parameters())
    with pytest.raises(ValueError, match="pose_head"):
        build_model(ModelConfig(pose_head="soft"))


def test_wide_channels_and_bad_configs():
    wide = build_model(ModelConfig(kind="sepn", channels="wide", height=64, width=64))
    narrow = build_model(ModelConfig(kind="sepn", channels="narrow", height=64, width=64))
    assert [b[0].out_channels for b in wide.encoder.blocks] == [32, 64, 128, 256, 256]
    assert [b[0].out_channels for b in narrow.encoder.blocks] == [8, 16, 32, 64, 128]
    assert [b[0].kernel_size[0] for b in wide.encoder.blocks] == [9, 7, 5, 3, 3]
    with pytest.raises(ValueError, match="kind"):
        build_model(ModelConfig(kind="sepnet"))
    with pytest.raises(ValueError, match="32x32"):
        build_model(ModelConfig(height=16, width=80))
    model = build_model(ModelConfig(kind="flow", height=60, width=80))
    with pytest.raises(ValueError, match=r"\(B, 3, 60, 80\)"):
        model(_batch(1, 120, 160))


def test_pose_path_matches_full_model_and_skips_decoder():
    torch.manual_seed(0)
    model = build_model(ModelConfig(kind="sepn_ja")).eval()
    batch = _batch(3, 60, 80)
    calls = []
    model.mask_decoder.register_forward_hook(lambda *a: calls.append(1))
    poses = model.poses(batch["points"], batch["joint_angles"])
    assert not calls
    out = model(batch)
    torch.testing.assert_close(poses, out["poses"])
    # The joint angles reach the poses, not the masks.
    other = model.poses(batch["points"], batch["joint_angles"] + 1.0)
    assert (other - poses).abs().max() > 1e-6
    _, masks = model.encode(batch["points"], batch["joint_angles"])
    _, masks2 = model.encode(batch["points"], batch["joint_angles"] + 1.0)
    torch.testing.assert_close(masks, masks2)


@pytest.mark.parametrize("kind", ["sepn", "se3net", "flow_ja"])
def test_control_changes_prediction(kind):
    torch.manual_seed(0)
    model = build_model(ModelConfig(kind=kind)).eval()
    batch = _batch(2, 60, 80)
    a = model(batch)["flow"]
    batch["control"] = batch["control"] + 1.0
    b = model(batch)["flow"]
    assert (a - b).abs().max() > 1e-7


def test_transform_layer_moves_each_part_rigidly():
    torch.manual_seed(0)
    B, K, H, W = 2, 3, 4, 5
    points = torch.randn(B, 3, H, W)
    parts = torch.randint(0, K, (B, H, W))
    masks = torch.nn.functional.one_hot(parts, K).permute(0, 3, 1, 2).float()
    T = se3_torch.pose_to_matrix(torch.randn(B, K, 6))
    out = transform_layer(points, masks, T)
    for b in range(B):
        for k in range(K):
            sel = parts[b] == k
            expected = se3_torch.transform_points(T[b, k], points[b][:, sel])
            torch.testing.assert_close(out[b][:, sel], expected)


def test_power_sharpening_schedule_and_stability():
    cfg = ModelConfig()
    sharpen = MaskSharpener(cfg).eval()
    logits = torch.randn(2, 8, 6, 7) * 3
    # At iteration 0 the power is 1: plain normalised sigmoids.
    s = torch.sigmoid(logits)
    torch.testing.assert_close(sharpen(logits), s / s.sum(1, keepdim=True))
    set_iteration(sharpen, 5000)
    noise, power = sharpen.schedule()
    assert power == pytest.approx(11.0) and noise == pytest.approx(0.04)
    torch.testing.assert_close(sharpen(logits), s**power / (s**power).sum(1, keepdim=True))
    set_iteration(sharpen, 10**6)
    assert sharpen.schedule() == (pytest.approx(0.1), pytest.approx(100.0))
    # Low logits: s^100 underflows to 0/0 in float32; the log-space form does not.
    s_low = torch.sigmoid(logits - 20) ** 100
    assert torch.isnan(s_low / s_low.sum(1, keepdim=True)).all()
    m = sharpen(logits - 20)
    assert torch.isfinite(m).all()
    torch.testing.assert_close(m.sum(1), torch.ones(2, 6, 7))
    assert (m.max(1).values > 0.99).float().mean() > 0.9  # nearly binary
    # Training adds noise; softmax mode ignores the schedule.
    sharpen.train()
    assert not torch.equal(sharpen(logits), sharpen(logits))
    soft = MaskSharpener(ModelConfig(masks="softmax"))
    torch.testing.assert_close(soft(logits), torch.softmax(logits, 1))


def test_bf16_autocast_keeps_heads_in_fp32():
    torch.manual_seed(0)
    model = build_model(ModelConfig(kind="sepn")).eval()
    batch = _batch(2, 60, 80)
    ref = model(batch)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(batch)
    assert out["poses"].dtype == out["deltas"].dtype == out["flow"].dtype == torch.float32
    torch.testing.assert_close(out["poses"], ref["poses"], atol=2e-3, rtol=0)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["sepn", "se3net", "flow"])
def test_each_family_can_fit_rigid_motion(kind):
    # Overfitting one batch of synthetic rigid motions: the wiring of masks, deltas,
    # transform layer and losses lets the flow error fall well below zero flow's.
    from synthetic_data import SyntheticPairs

    from sepn_drake.learning.losses import flow_error, has_depth
    from sepn_drake.learning.train_config import TrainConfig
    from sepn_drake.learning.training import compute_losses

    torch.set_num_threads(1)  # OpenMP threads competing for shared cores are far slower
    data = SyntheticPairs(8)
    batch = collate([data[i] for i in range(8)])
    config = TrainConfig(model=ModelConfig(kind=kind, height=32, width=32), min_moving=10)
    torch.manual_seed(0)
    model = build_model(config.model)
    optimizer = torch.optim.Adam(model.parameters(), 1e-3)
    for _ in range(400):
        out = model(batch)
        loss = compute_losses(out, batch, config)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    valid = has_depth(batch["points"])
    err = flow_error(out["flow"], batch["flow"], valid)  # train mode: BN statistics lag
    zero = flow_error(torch.zeros_like(batch["flow"]), batch["flow"], valid)
    assert err < 0.3 * zero


def test_flow_net_control_at_every_scale_starts_as_the_bottleneck_net():
    # The per-stage scale and shift start at zero, so at initialisation the every-scale net
    # predicts what the bottleneck-fused net with the same weights does; after a change of
    # the stage layers, the control reaches the flow through them as well.
    torch.manual_seed(0)
    plain = build_model(ModelConfig(kind="flow_ja")).eval()
    every = build_model(ModelConfig(kind="flow_ja", control_fusion="every_scale")).eval()
    assert len(every.film) == 4
    missing = every.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("film.") for k in missing)
    batch = _batch(2, 60, 80)
    torch.testing.assert_close(every(batch)["flow"], plain(batch)["flow"])
    with torch.no_grad():
        for layer in every.film:
            layer[-1].weight.normal_(0, 0.1)
    assert (every(batch)["flow"] - plain(batch)["flow"]).abs().max() > 1e-6
    with pytest.raises(ValueError, match="control_fusion"):
        build_model(ModelConfig(kind="flow", control_fusion="everywhere"))
