"""The sensor-to-model area resize: points, majority parts and exact block-averaged flow."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sepn_drake.config import CameraConfig, ConfigError, load_station_config
from sepn_drake.sim.camera import CameraGeometry, Intrinsics, depth_to_xyz
from sepn_drake.sim.ground_truth import flow_from_link_poses
from sepn_drake.sim.resize import (
    area_resize,
    flow_from_part_moments,
    move_part_moments,
)


def exp_se3(xi):
    """A rigid transform from a rotation vector xi[:3] and a translation xi[3:]."""
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix()
    X[:3, 3] = xi[3:]
    return X


SENSOR = Intrinsics(width=16, height=12, fx=20.0, fy=20.0, cx=7.5, cy=5.5)


def _scene(rng):
    """A random depth image with holes (0 and inf) and a random mix of parts."""
    depth = rng.uniform(0.8, 2.0, (12, 16)).astype(np.float32)
    depth[rng.random((12, 16)) < 0.15] = 0.0
    depth[rng.random((12, 16)) < 0.05] = np.inf
    depth[:4, :4] = 0.0  # a whole 4x4 block without depth
    parts = rng.integers(0, 8, (12, 16)).astype(np.uint8)
    parts[4:8, 4:8] = 3  # a block of one part
    return depth, parts


def test_points_are_the_mean_of_valid_sensor_points(rng):
    depth, parts = _scene(rng)
    out = area_resize(depth, parts, SENSOR, 4)
    xyz = depth_to_xyz(depth, SENSOR)
    for r in range(3):
        for c in range(4):
            block = xyz[:, 4 * r:4 * r + 4, 4 * c:4 * c + 4].reshape(3, -1)
            ok = block[2] > 0
            if ok.any():
                np.testing.assert_allclose(out["points"][:, r, c], block[:, ok].mean(axis=1),
                                           rtol=1e-5)
                ids = parts[4 * r:4 * r + 4, 4 * c:4 * c + 4].ravel()[ok]
                counts = np.bincount(ids, minlength=8)
                assert counts[out["parts"][r, c]] == counts.max()
                assert out["part_share"][r, c] == pytest.approx(counts.max() / ok.sum())
    # A block with no valid pixel reads as no depth and background.
    assert (out["points"][:, 0, 0] == 0).all() and out["parts"][0, 0] == 0
    assert out["parts"][1, 1] == 3 and out["part_share"][1, 1] == 1.0


def test_flow_from_moments_is_the_block_average_of_sensor_flow(rng):
    depth, parts = _scene(rng)
    out = area_resize(depth, parts, SENSOR, 4)
    poses_t = np.stack([exp_se3(rng.normal(0, 0.5, 6)) for _ in range(7)])
    poses_ts = np.stack([exp_se3(rng.normal(0, 0.05, 6)) @ X for X in poses_t])
    xyz = depth_to_xyz(depth, SENSOR)
    flow = flow_from_link_poses(xyz, parts, poses_t, poses_ts)
    valid = xyz[2] > 0
    n = valid.reshape(3, 4, 4, 4).sum(axis=(1, 3))
    expected = (flow * valid).reshape(3, 3, 4, 4, 4).sum(axis=(2, 4)) / np.maximum(n, 1)
    got = flow_from_part_moments(out["part_moments"], poses_t, poses_ts)
    np.testing.assert_allclose(got, expected, atol=1e-6)
    assert np.abs(expected).max() > 0.01  # the test moves something
    # Moving the camera moves the moments as it moves the points.
    X = exp_se3(np.array([0.01, -0.02, 0.03, 0.02, 0.01, -0.01]))
    moved = move_part_moments(X, out["part_moments"])
    np.testing.assert_allclose(moved[:, 0], out["part_moments"][:, 0])
    got = flow_from_part_moments(moved, X @ poses_t, X @ poses_ts)
    np.testing.assert_allclose(got, np.einsum("ij,jhw->ihw", X[:3, :3], expected), atol=1e-6)


def test_factor_one_is_one_ray_a_pixel(rng):
    depth, parts = _scene(rng)
    out = area_resize(depth, parts, SENSOR, 1)
    np.testing.assert_array_equal(out["points"], depth_to_xyz(depth, SENSOR))
    valid = depth_to_xyz(depth, SENSOR)[2] > 0
    np.testing.assert_array_equal(out["parts"], np.where(valid, parts, 0))


def test_sizes_that_do_not_divide_are_refused(tmp_path):
    with pytest.raises(ValueError, match="integer multiple"):
        CameraGeometry.from_config(CameraConfig(width=5, height=4, sensor_width=16,
                                                sensor_height=12))
    path = tmp_path / "bad.yaml"
    path.write_text("camera:\n  sensor_width: 300\n  sensor_height: 240\n")
    with pytest.raises((ConfigError, ValueError), match="camera.sensor_width"):
        load_station_config(path).validate()


def test_the_servos_point_cloud_is_the_recordings_without_rendering_labels(station):
    """The point cloud (what a servo reads) comes from the depth image alone: evaluating it
    leaves the sensor's label image unrendered, and it equals the ground-truth path's
    points bit for bit."""
    context = station.CreateDefaultContext()
    sensor = station.GetSubsystemByName("camera")
    labels = sensor.label_image_output_port().cache_entry()
    sensor_context = sensor.GetMyContextFromRoot(context)
    points = station.GetOutputPort("camera.point_cloud_image").Eval(context)
    assert labels.is_out_of_date(sensor_context)
    station.GetOutputPort("camera.part_moments").Eval(context)  # the recording's path
    assert not labels.is_out_of_date(sensor_context)
    resize = station.GetSubsystemByName("resize")
    resized = resize.GetOutputPort("resized").Eval(resize.GetMyContextFromRoot(context))
    np.testing.assert_array_equal(points, resized["points"])
    assert (points[2] > 0).sum() > 1000
