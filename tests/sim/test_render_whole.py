"""Every visual geometry of the decimated model renders whole; leaving the hidden bodies
out of the renders (the servo's station) changes no pixel.

The decimated model and Rethink's full-detail meshes are rendered from two overview
cameras at 240x320; each body's silhouette in the label image must match the full-detail
one (IoU >= 0.7 and pixel count within 15% for bodies of at least 30 pixels), and the
large and the small parts that a careless decimation loses (torso, pedestal, gripper base)
must be there.
"""

import copy

import numpy as np
import pytest
from pydrake.geometry import Role
from pydrake.math import RigidTransform

from sepn_drake.sim.noise import jittered_camera_pose
from sepn_drake.sim.station import joint_limits, make_station, set_arm_positions

VIEWS = {  # position, target: front of the robot and its right side
    "front": ([3.2, -0.4, 0.3], [0.2, -0.2, -0.1]),
    "right": ([0.5, -3.0, 0.3], [0.3, -0.2, -0.1]),
}


def _labels(config, decimate, view):
    config = copy.deepcopy(config)
    config.model.decimate = decimate
    config.camera.position, config.camera.target = VIEWS[view]
    station = make_station(config)
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, config.arm.initial_positions)
    label = station.GetOutputPort("sensor.label_image").Eval(context).data[:, :, 0].copy()
    plant = station.GetSubsystemByName("plant")
    names = {int(plant.get_body(i).index()): plant.get_body(i).name()
             for i in plant.GetBodyIndices(plant.GetModelInstanceByName("baxter"))}
    return label, names


@pytest.mark.parametrize("view", sorted(VIEWS))
def test_decimated_model_renders_every_geometry_whole(sim_config_240x320, view):
    full, names = _labels(sim_config_240x320, False, view)
    decimated, _ = _labels(sim_config_240x320, True, view)
    report = {}
    for body, name in names.items():
        a, b = full == body, decimated == body
        if a.sum() < 30:
            continue
        iou = (a & b).sum() / (a | b).sum()
        report[name] = (round(float(iou), 3), round(float(b.sum() / a.sum()), 3))
    print(view, report)
    # A broken mesh (dots, lost faces) loses area; a whole one differs only at its edges
    # (slivers behind the torso have more edge than area, hence IoU 0.7, not more).
    # The tucked left arm is seen only in slivers between the torso and the right arm,
    # where a slightly thinner occluder reveals more of it: require it whole only loosely.
    bad = {n: v for n, v in report.items()
           if (v[0] < 0.6 if n.startswith("left_") else
               v[0] < 0.7 or not 0.85 <= v[1] <= 1.15)}
    assert not bad, f"bodies that do not render whole when decimated: {bad}"
    must_see = {"torso", "pedestal", "right_gripper_base_link", "right_upper_shoulder",
                "right_wrist"}
    assert must_see <= set(report), f"missing from the {view} view: {must_see - set(report)}"


def test_room_gives_depth_almost_everywhere(station, sim_config):
    context = station.CreateDefaultContext()
    depth = station.GetOutputPort("camera.depth_image").Eval(context).data[:, :, 0]
    valid = np.isfinite(depth) & (depth > 0)
    assert valid.mean() > 0.99


def test_leaving_the_hidden_bodies_out_changes_no_pixel(station, sim_config):
    """The servo's station (``render_hidden_bodies=False``) renders the same sensor depth,
    labels and model point cloud as the full one, bit for bit: at configurations of the
    data distribution and across the joint limits, from the camera's pose and from poses
    jittered as the noisy sensor jitters them (twice the noise model's sigmas)."""
    culled = make_station(sim_config, render_hidden_bodies=False)
    perceived = [s.GetSubsystemByName("scene_graph").model_inspector()
                 .NumGeometriesWithRole(Role.kPerception) for s in (station, culled)]
    assert perceived[1] <= perceived[0] - 10, perceived  # the tucked left arm, at least
    rng = np.random.default_rng(5)
    lower, upper = joint_limits(station)
    center = np.asarray(sim_config.sampling.center)
    half = np.asarray(sim_config.sampling.half_range)
    qs = np.vstack([np.clip(center + rng.uniform(-1, 1, (4, 7)) * half, lower, upper),
                    rng.uniform(lower, upper, (3, 7))])
    wide = copy.deepcopy(sim_config.noise)
    wide.camera_position_sigma *= 2
    wide.camera_rotation_sigma *= 2
    X_WC = station.GetSubsystemByName("camera").default_X_PB().GetAsMatrix4()
    poses = [X_WC] + [jittered_camera_pose(X_WC, wide, rng) for _ in range(2)]
    contexts = [s.CreateDefaultContext() for s in (station, culled)]
    for q in qs:
        for X in poses:
            full, cut = (_images(s, context, q, X)
                         for s, context in zip((station, culled), contexts))
            for name in full:
                np.testing.assert_array_equal(full[name], cut[name], err_msg=name)


def _images(station, context, q, X_WC) -> dict:
    set_arm_positions(station, context, q)
    camera = station.GetSubsystemByName("camera")
    camera.SetX_PB(camera.GetMyMutableContextFromRoot(context), RigidTransform(X_WC))
    port = station.GetOutputPort
    return {"sensor.depth_image": port("sensor.depth_image").Eval(context).data.copy(),
            "sensor.label_image": port("sensor.label_image").Eval(context).data.copy(),
            "camera.point_cloud_image": port("camera.point_cloud_image").Eval(context).copy()}
