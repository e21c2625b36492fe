import numpy as np
import pytest
import torch
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix

from sepn_drake.sim import se3, se3_torch


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


# Angles from 0 through tiny and moderate to just below pi, about assorted axes.
ANGLES = [0.0, 1e-9, 1e-5, 0.3, 1.0, 2.5, np.pi - 1e-3, np.pi - 1e-6]
AXES = [_unit([1, 0, 0]), _unit([0, 0, 1]), _unit([1, -2, 0.5]), _unit([-0.3, 0.2, 0.9])]


@pytest.mark.parametrize("angle", ANGLES)
def test_axis_angle_to_rotation_matches_drake(angle):
    for axis in AXES:
        expected = RotationMatrix(AngleAxis(angle, axis)).matrix()
        got = se3_torch.axis_angle_to_rotation(torch.tensor(angle * axis))
        np.testing.assert_allclose(got.numpy(), expected, atol=1e-12)


@pytest.mark.parametrize("angle", ANGLES)
def test_rotation_to_axis_angle_matches_drake(angle):
    for axis in AXES:
        R = RotationMatrix(AngleAxis(angle, axis))
        got = se3_torch.rotation_to_axis_angle(torch.tensor(R.matrix())).numpy()
        aa = R.ToAngleAxis()
        expected = aa.angle() * aa.axis()
        if angle > np.pi - 1e-5:
            # At pi, v and -v are the same rotation; compare the rotations.
            np.testing.assert_allclose(np.linalg.norm(got), aa.angle(), atol=1e-9)
            np.testing.assert_allclose(
                RotationMatrix(AngleAxis(np.linalg.norm(got), _unit(got))).matrix(),
                R.matrix(), atol=1e-9)
        else:
            np.testing.assert_allclose(got, expected, atol=1e-9)


def test_batched_pose_compose_inverse_match_rigid_transform():
    rng = np.random.default_rng(0)
    poses = torch.tensor(rng.normal(size=(5, 4, 6)))  # arbitrary leading batch dims
    T = se3_torch.pose_to_matrix(poses)
    assert T.shape == (5, 4, 3, 4)
    drake = [[RigidTransform(RotationMatrix(AngleAxis(np.linalg.norm(p[3:]), _unit(p[3:]))),
                             p[:3]) for p in row] for row in poses.numpy()]
    X = np.array([[x.GetAsMatrix4() for x in row] for row in drake])
    np.testing.assert_allclose(se3_torch.to_homogeneous(T).numpy(), X, atol=1e-12)

    AB = se3_torch.compose(T[:, :2], T[:, 2:])
    np.testing.assert_allclose(se3_torch.to_homogeneous(AB).numpy(), X[:, :2] @ X[:, 2:],
                               atol=1e-12)
    np.testing.assert_allclose(se3_torch.to_homogeneous(se3_torch.inverse(T)).numpy(),
                               se3.inverse(X), atol=1e-12)
    # Round trip through the 6-D form (angles of normal(0,1)^3 stay below pi here).
    assert np.all(np.linalg.norm(poses[..., 3:].numpy(), axis=-1) < np.pi)
    np.testing.assert_allclose(se3_torch.matrix_to_pose(T).numpy(), poses.numpy(), atol=1e-9)


def test_transform_points_matches_numpy():
    rng = np.random.default_rng(1)
    T = se3_torch.pose_to_matrix(torch.tensor(rng.normal(size=(1, 6))))
    p = rng.normal(size=(3, 10))
    got = se3_torch.transform_points(T, torch.tensor(p)[None])[0].numpy()
    X = se3_torch.to_homogeneous(T)[0].numpy()
    np.testing.assert_allclose(got, se3.transform_points(X, p), atol=1e-12)


def test_pose_shape_is_checked():
    with pytest.raises(ValueError, match="6 numbers"):
        se3_torch.pose_to_matrix(torch.zeros(2, 7))


@pytest.mark.parametrize("scale", [0.0, 1e-6, 0.5, 3.0])
def test_gradients_are_finite_and_correct(scale):
    # Near zero (the pose head starts at identity) and, with scale 3, close to pi.
    torch.manual_seed(0)
    pose = torch.randn(3, 6, dtype=torch.float64)
    pose[:, 3:] = scale * pose[:, 3:] / pose[:, 3:].norm(dim=-1, keepdim=True)
    pose.requires_grad_(True)
    other = se3_torch.pose_to_matrix(torch.randn(3, 6, dtype=torch.float64))

    def f(p):
        T = se3_torch.pose_to_matrix(p)
        return se3_torch.compose(se3_torch.inverse(T), other)

    assert torch.autograd.gradcheck(f, (pose,))
    f(pose).sum().backward()
    assert torch.isfinite(pose.grad).all()
