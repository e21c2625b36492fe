"""Ground-truth flow and visibility from kinematics, checked against independent renders."""

import numpy as np

from sepn_drake.data.sampling import sample_configurations
from sepn_drake.sim.camera import CameraGeometry, project
from sepn_drake.sim.ground_truth import flow_from_link_poses, visibility_mask
from sepn_drake.sim.station import joint_limits, set_arm_positions


def _frame(station, context, q):
    set_arm_positions(station, context, q)
    return (station.GetOutputPort("camera.point_cloud_image").Eval(context).copy(),
            station.GetOutputPort("camera.part_image").Eval(context).copy(),
            station.GetOutputPort("baxter.link_poses_in_camera").Eval(context).copy())


def test_flow_of_a_known_rigid_motion():
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (3, 6, 8)).astype(np.float32)
    points[2] = np.abs(points[2]) + 0.5
    ids = rng.integers(0, 8, (6, 8))
    poses_t = np.tile(np.eye(4), (7, 1, 1))
    poses_ts = poses_t.copy()
    angle = 0.3
    poses_ts[2, :3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                           [0, 0, 1]]
    poses_ts[2, :3, 3] = [0.1, -0.2, 0.05]
    flow = flow_from_link_poses(points, ids, poses_t, poses_ts)
    moved = points[:, ids == 3]
    expected = poses_ts[2, :3, :3] @ moved + poses_ts[2, :3, 3:4] - moved
    np.testing.assert_allclose(flow[:, ids == 3], expected, atol=1e-6)
    assert np.all(flow[:, ids != 3] == 0)


def test_flow_agrees_with_an_independent_render_at_240x320(station_240x320,
                                                           sim_config_240x320, rng):
    """x_t + flow, projected into frame t+s, lands on the surface rendered at t+s.

    Tolerance: 2 mm plus two pixel footprints (z / f) at the point's depth. The moved
    point is compared with the depth at its nearest pixel; rounding to that pixel moves
    it up to 0.7 px, which on a surface inclined to the view changes depth by up to about
    a footprint per pixel, so two footprints cover surfaces up to ~70 degrees.
    """
    station, config = station_240x320, sim_config_240x320
    K = CameraGeometry.from_config(config.camera).model
    lower, upper = joint_limits(station)
    context = station.CreateDefaultContext()
    fractions = []
    for q in sample_configurations(config.sampling, lower, upper, 12, rng):
        # Two frames 2 apart at 30 Hz under joint speeds up to ~1 rad/s.
        q_next = np.clip(q + rng.uniform(-0.07, 0.07, 7), lower, upper)
        x0, p0, T0 = _frame(station, context, q)
        x1, p1, T1 = _frame(station, context, q_next)
        flow = flow_from_link_poses(x0, p0, T0, T1)
        assert np.all(flow[:, p0 == 0] == 0.0)  # background flow is exactly zero
        visible = visibility_mask(x0, p0, flow, x1, p1, K)
        moved = x0 + flow
        col, row = (np.rint(v) for v in project(moved, K))
        inside = (col >= 0) & (col < K.width) & (row >= 0) & (row < K.height)
        arm = (p0 > 0) & visible & inside
        assert arm.sum() > 1000
        z_rendered = x1[2][row[arm].astype(int), col[arm].astype(int)]
        z_moved = moved[2][arm]
        tolerance = 0.002 + 2.0 * z_moved / K.fx
        fractions.append(np.mean(np.abs(z_rendered - z_moved) < tolerance))
    print("agreement per pair:", np.round(fractions, 3))
    assert min(fractions) >= 0.95


def test_visibility_marks_occluded_and_vanished_points(station, sim_config):
    K = CameraGeometry.from_config(sim_config.camera).model
    context = station.CreateDefaultContext()
    q = np.asarray(sim_config.arm.initial_positions)
    x0, p0, T0 = _frame(station, context, q)
    # Identity motion: every point with depth is visible again.
    flow = flow_from_link_poses(x0, p0, T0, T0)
    np.testing.assert_allclose(flow, 0.0, atol=1e-6)
    visible = visibility_mask(x0, p0, flow, x0, p0, K)
    assert visible[x0[2] > 0].all()
    # Wrong poses (the wrist's pose shifted 20 cm): its points are not found at t+s.
    shifted = T0.copy()
    shifted[6, :3, 3] += [0.2, 0.0, 0.0]
    flow = flow_from_link_poses(x0, p0, T0, shifted)
    visible = visibility_mask(x0, p0, flow, x0, p0, K)
    assert visible[p0 == 7].mean() < 0.05
    assert visible[(p0 > 0) & (p0 < 7)].all()


def test_flow_equals_the_per_part_mask_reference():
    """The sorted-pixel flow gives the earlier per-part-mask computation bit for bit."""
    from scipy.spatial.transform import Rotation

    from sepn_drake.sim.ground_truth import NUM_PARTS, flow_from_link_poses, part_motions

    rng = np.random.default_rng(3)
    H, W = 48, 64
    points = rng.normal(0, 0.3, (3, H, W)).astype(np.float32)
    points[2] += 1.5
    points[2][rng.random((H, W)) < 0.1] = 0
    parts = np.where(rng.random((H, W)) < 0.6, 0, rng.integers(1, 8, (H, W))).astype(np.uint8)
    poses = []
    for _ in range(2):
        T = np.tile(np.eye(4), (7, 1, 1))
        T[:, :3, :3] = Rotation.random(7, random_state=rng.integers(1 << 30)).as_matrix()
        T[:, :3, 3] = rng.normal(0, 1, (7, 3))
        poses.append(T)
    D = part_motions(*poses)
    ids = np.where(points[2] > 0, parts, 0)
    reference = np.zeros_like(points)
    for k in range(1, NUM_PARTS + 1):
        mask = ids == k
        p = points[:, mask].astype(np.float64)
        reference[:, mask] = (D[k, :3, :3] - np.eye(3)) @ p + D[k, :3, 3:4]
    np.testing.assert_array_equal(flow_from_link_poses(points, parts, *poses), reference)
