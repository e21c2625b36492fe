"""The 60x80 servo step's fast path (issue 20) against the unmodified computations on a
fixed input: the folded channels-last encoder against the net's own modules, the
transition's shared pose embedding against its forward, Rodrigues against roma."""

import numpy as np
import roma
import torch
from keypoint_nets import keypoint_net

from sepn_drake.config import REPO_ROOT
from sepn_drake.control.runtimes import FoldedEncoder, pose_encoder
from sepn_drake.control.servo_models import LearnedPoses, LearnedTransition
from sepn_drake.learning.checkpoints import load_model
from sepn_drake.learning.models import ModelConfig, build_model
from sepn_drake.sim import se3_torch

CHECKPOINTS = REPO_ROOT / "models" / "checkpoints"


def _cloud(batch=1, height=60, width=80, seed=0):
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(batch, 3, height, width, generator=g) * 0.3
    points[:, 2] += 1.5
    return points


def test_eager_fp32_poses_match_the_module_path_on_the_shipped_checkpoints():
    # Depth only, +JA, and the keypoint head (it reads two of the encoder's inner maps; no
    # shipped checkpoint has it: the depth-only one's trained encoder with one, keypoint_nets).
    nets = {name: load_model(CHECKPOINTS / name)[0]
            for name in ("table1_sensor/sepn.pt", "sepn_ja_cpu_60x80.pt")}
    nets["keypoints"] = keypoint_net(CHECKPOINTS / "sepn_cpu_60x80.pt")
    for name, net in nets.items():
        x = _cloud()
        q = torch.linspace(-0.5, 0.5, 7)[None] if net.config.joint_angles else None
        with torch.no_grad():
            reference = net.poses(x, q)  # the nn.Module path, unchanged
        fast = pose_encoder(net, "eager", "fp32")(x, q)
        assert float((fast - reference).abs().max()) < 1e-5, name  # the rule: 1e-3
        poses = LearnedPoses(net, "fp32")(x[0].numpy(), None if q is None else q[0].numpy())
        np.testing.assert_allclose(poses, reference[0].numpy(), atol=1e-5)


def test_folded_encoder_keeps_a_batchnorm_with_a_negative_scale_apart():
    torch.manual_seed(0)
    net = build_model(ModelConfig(height=32, width=32)).eval()
    bn = net.encoder.blocks[1][2]
    with torch.no_grad():  # a negative scale does not commute with the max-pool
        bn.weight[3] = -0.7
        bn.running_mean.uniform_(-0.2, 0.2)
        bn.running_var.uniform_(0.5, 2.0)
    folded = FoldedEncoder(net.encoder)
    assert folded.blocks[1][3] is not None and folded.blocks[0][3] is None
    x = _cloud(2, 32, 32)
    with torch.no_grad():
        for a, b in zip(folded(x), net.encoder(x), strict=True):
            assert float((a - b).abs().max()) < 1e-5


def test_transition_residuals_match_its_forward():
    net, _ = load_model(CHECKPOINTS / "table1_sensor" / "sepn.pt")
    with torch.no_grad():
        P, goal = net.poses(_cloud(2))
    joints = np.arange(6)
    U = np.vstack([np.zeros((1, 6)), 1e-3 * np.eye(6), [[0.3, -0.2, 0.1, 0.5, 0.0, -0.4]]])
    got = LearnedTransition(net).residuals(P.numpy(), goal.numpy(), joints)(U)
    full = torch.zeros(len(U), 7)
    full[:, :6] = torch.as_tensor(U, dtype=torch.float32)
    batch = P[None].expand(len(U), -1, -1, -1)
    with torch.no_grad():  # the transition as trained: one forward on the whole batch
        expected = (se3_torch.compose(net.transition(batch, full), batch) - goal).flatten(1)
    np.testing.assert_allclose(got, expected.double().numpy(), atol=1e-6)


def test_rodrigues_matches_roma_and_has_a_gradient_at_zero():
    v = torch.randn(64, 3, generator=torch.Generator().manual_seed(0)) * 1.5
    v[:4] *= torch.tensor([0.0, 1e-9, 1e-5, 1e-3])[:, None]
    for dtype, tol in ((torch.float32, 2e-6), (torch.float64, 1e-12)):
        x = v.to(dtype)
        got = se3_torch.axis_angle_to_rotation(x)
        assert float((got - roma.rotvec_to_rotmat(x)).abs().max()) < tol
    zero = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(se3_torch.axis_angle_to_rotation, (zero,))


def test_numpy_transition_and_rodrigues_match_torch():
    from sepn_drake.control.servo_models import NumpyTransition
    from sepn_drake.sim import se3

    v = torch.randn(64, 3, generator=torch.Generator().manual_seed(1)) * 1.5
    v[:2] *= 0.0
    np.testing.assert_allclose(se3.axis_angle_to_rotation(v.double().numpy()),
                               se3_torch.axis_angle_to_rotation(v.double()).numpy(), atol=1e-12)
    net, _ = load_model(CHECKPOINTS / "table1_sensor" / "sepn.pt")
    with torch.no_grad():
        P = net.poses(_cloud())[0]
        controls = torch.randn(9, 7, generator=torch.Generator().manual_seed(2))
        expected = net.transition(P[None].expand(9, -1, -1, -1), controls).numpy()
    fast = NumpyTransition(net.transition)
    got = fast.deltas(fast.embed_poses(P.numpy()), controls.numpy())
    assert got.dtype == np.float32 and got.shape == expected.shape
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_servo_residual_calls_and_gradient_agree():
    """The backprop method's torch residual and the steps' numpy one are the same r(u)."""
    net, _ = load_model(CHECKPOINTS / "table1_sensor" / "sepn.pt")
    with torch.no_grad():
        P, goal = net.poses(_cloud(2))
    r = LearnedTransition(net).residuals(P.numpy(), goal.numpy(), np.arange(6))
    r0, _ = r.gradient(1000.0)
    np.testing.assert_allclose(r(np.zeros((1, 6)))[0], r0, atol=1e-6)


@torch.no_grad()
def torch_predict(net, horizon, poses, controls, periods):
    """Poses (B, K, 3, 4) and controls (B, 7) -> the poses ``periods`` servo periods ahead,
    float64, in one call of the torch transition net: the reference for the NumPy one."""
    P = torch.tensor(np.asarray(poses), dtype=torch.float32)
    u = torch.tensor(np.asarray(controls), dtype=torch.float32)
    moved = se3_torch.compose(net.transition(P, u), P).double().numpy()
    P = P.double().numpy()
    return P + (moved - P) * (periods / horizon)


def test_numpy_rollouts_match_the_torch_transition():
    """PoseMPC's rollouts on the NumPy transition: every pose of 64 trajectories over the
    default horizon, each step 3 periods (the default move blocking), within 1e-5 of the
    same rollouts through the torch net (``torch_predict``), on the shipped +JA weights."""
    from sepn_drake.control.mpc import Rollouts

    net, _ = load_model(CHECKPOINTS / "sepn_ja_cpu_60x80.pt")
    with torch.no_grad():
        P = net.poses(_cloud(), torch.linspace(-0.5, 0.5, 7)[None])[0].numpy()
    transition = LearnedTransition(net, horizon=2.0)
    U = np.random.default_rng(3).uniform(-1, 1, (64, 8, 7))
    step = Rollouts(transition, range(7), periods=3).step

    class TorchRollouts:  # the same transition through the torch net
        def rollout(self, poses, controls, periods):
            poses = np.broadcast_to(poses, (len(controls), *np.shape(poses)[-3:]))
            return torch_predict(net, transition.horizon, poses, controls, periods)

    got = Rollouts(transition, range(7), periods=3).trajectories(P, U)
    expected = Rollouts(TorchRollouts(), range(7), periods=3).trajectories(P, U)
    assert got.shape == (64, 8, *P.shape) and got.dtype == np.float64
    assert np.abs(got[:, -1] - P).max() > 0.01  # the rollouts move the poses
    np.testing.assert_allclose(got, expected, atol=1e-5, rtol=0)
    np.testing.assert_allclose(step(P[None], U[:1, 0]), torch_predict(
        net, transition.horizon, P[None], U[:1, 0], 3), atol=1e-6, rtol=0)
