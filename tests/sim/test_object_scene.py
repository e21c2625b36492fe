"""The object scene: a box on a table in the arm's plant (sepn_drake.sim.object_scene)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from sepn_drake.config import DIAGRAMS_DIR, ConfigError, load_station_config
from sepn_drake.sim import object_scene
from sepn_drake.sim.ground_truth import OBJECT_PART, flow_from_link_poses
from sepn_drake.sim.station import set_arm_positions, station_plant

PUSH = DIAGRAMS_DIR / "push.yaml"
FINGERPRINT = Path(__file__).parents[1] / "data" / "arm_only_fingerprint.json"


def _fingerprint_module():
    spec = importlib.util.spec_from_file_location("arm_only_fingerprint",
                                                  FINGERPRINT.with_suffix(".py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


FP = _fingerprint_module()


@pytest.fixture(scope="module")
def arm_only():
    """The fingerprint's 8 frames, recorded by today's code; and the stored fingerprint."""
    return FP.record(), json.loads(FINGERPRINT.read_text())


def test_arm_only_recording_is_what_it_was_before_the_object(arm_only):
    """Labels, integers and metadata bit for bit; floats within 8 float32 ulps of their
    size (tests/data/arm_only_fingerprint.py says why: the mesh cache a CPU builds)."""
    recording, stored = arm_only
    assert FP.differences(recording, stored) == {}


def _moved_further(recording, metres):
    """The points of the recording's least-seen link moved ``metres`` further along their
    rays: what that link's surface moved as far back from the camera would record."""
    parts = recording["parts"]
    counts = np.bincount(parts.ravel(), minlength=8)[1:8]
    link = 1 + int(np.argmin(np.where(counts > 0, counts, counts.max() + 1)))
    points = recording["points"].copy()
    for t in range(len(points)):
        on = (parts[t] == link) & (points[t, 2] > 0)
        points[t][:, on] *= (points[t, 2, on] + metres) / points[t, 2, on]
    return {**recording, "points": points}


def _label_flipped(recording):
    parts = recording["parts"].copy()
    parts[3, 30, 40] = (parts[3, 30, 40] + 1) % 8
    return {**recording, "parts": parts}


def _link_moved(recording, metres):
    poses = recording["link_poses"].copy()
    poses[:, 6, 0, 3] += metres
    return {**recording, "link_poses": poses}


def _rounded(recording, ulps):
    """Every float32 value moved ``ulps`` float32 spacings up: the size of what another
    CPU's mesh cache changes (1 or 2 ulps, on a few values)."""
    out = dict(recording)
    for name, value in recording.items():
        if isinstance(value, np.ndarray) and value.dtype == np.float32:
            for _ in range(ulps):
                value = np.nextafter(value, np.float32(np.inf))
            out[name] = value
    return out


def test_a_real_change_fails_the_check(arm_only):
    """1e-4 m on the least-seen link's points, one label, or 1e-4 m in a link's pose
    fails; every float32 value 2 ulps off (the rounding another CPU gives) passes."""
    recording, stored = arm_only
    further = FP.differences(_moved_further(recording, 1e-4), stored)
    assert list(further) == ["points"]
    # ... by far: its per-label sums are off by tens of tolerances.
    assert FP.measure(_moved_further(recording, 1e-4), stored)["points"]["sums"] > 30
    assert "parts" in FP.differences(_label_flipped(recording), stored)
    assert list(FP.differences(_link_moved(recording, 1e-4), stored)) == ["link_poses"]
    assert FP.differences(_rounded(recording, 2), stored) == {}


def test_the_station_shows_the_object_as_its_own_part(push_config, push_station):
    context = push_station.CreateDefaultContext()
    plant = station_plant(push_station)
    plant_context = plant.GetMyMutableContextFromRoot(context)
    X_WO = object_scene.rest_pose(push_config.object, [0.62, -0.28], 0.3).GetAsMatrix4()
    object_scene.set_object_pose(plant, plant_context, X_WO)
    X_CO = push_station.GetOutputPort("object.pose_in_camera").Eval(context)
    X_WC = push_station.GetOutputPort("camera.pose").Eval(context).GetAsMatrix4()
    np.testing.assert_allclose(X_WC @ X_CO, X_WO, atol=1e-12)
    parts = push_station.GetOutputPort("camera.part_image").Eval(context)
    assert (parts == OBJECT_PART).sum() > 20
    moments = push_station.GetOutputPort("camera.part_moments").Eval(context)
    assert moments.shape[0] == OBJECT_PART  # 7 links and the object
    # The object's pixels lie on the box: within its half diagonal of its centre (all but
    # the blocks it shares with the wall behind, whose points average the two).
    points = push_station.GetOutputPort("camera.point_cloud_image").Eval(context)
    share = push_station.GetOutputPort("camera.part_share").Eval(context)
    on_box = points[:, (parts == OBJECT_PART) & (share == 1)].T
    reach = 0.5 * np.linalg.norm(push_config.object.size) + 0.005
    assert len(on_box) > 10
    assert np.linalg.norm(on_box - X_CO[:3, 3], axis=1).max() < reach


def test_ground_truth_flow_moves_the_object_pixels_with_the_box(push_config, push_station):
    context = push_station.CreateDefaultContext()
    plant = station_plant(push_station)
    plant_context = plant.GetMyMutableContextFromRoot(context)
    object_scene.set_object_pose(plant, plant_context, object_scene.rest_pose(
        push_config.object, [0.62, -0.28], 0.0))
    poses = np.concatenate([
        push_station.GetOutputPort("baxter.link_poses_in_camera").Eval(context),
        push_station.GetOutputPort("object.pose_in_camera").Eval(context)[None]])
    moved = poses.copy()
    moved[-1, :3, 3] += [0.01, 0.0, 0.02]  # the box alone moves
    points = push_station.GetOutputPort("camera.point_cloud_image").Eval(context)
    parts = push_station.GetOutputPort("camera.part_image").Eval(context)
    flow = flow_from_link_poses(points, parts, poses, moved)
    box = (parts == OBJECT_PART) & (points[2] > 0)
    np.testing.assert_allclose(flow[:, box].T, np.tile([0.01, 0.0, 0.02], (box.sum(), 1)),
                               atol=1e-6)
    assert np.abs(flow[:, ~box]).max() < 1e-9


def test_the_box_rests_still_on_the_table(push_config, push_station):
    simulator = Simulator(push_station)
    context = simulator.get_mutable_context()
    push_station.GetInputPort("baxter.velocity_command").FixValue(context, np.zeros(7))
    set_arm_positions(push_station, context, np.asarray(push_config.arm.initial_positions))
    plant = station_plant(push_station)
    plant_context = plant.GetMyMutableContextFromRoot(context)
    object_scene.set_object_pose(plant, plant_context, object_scene.rest_pose(
        push_config.object, [0.6, -0.3], 0.2))
    simulator.AdvanceTo(0.5)
    settled = object_scene.object_pose_in_world(plant, plant_context)
    simulator.AdvanceTo(1.5)
    distance, angle = object_scene.planar_error(
        settled, object_scene.object_pose_in_world(plant, plant_context))
    assert distance < 1e-4 and angle < 1e-3
    top = push_config.object.table.top_z + 0.5 * push_config.object.size[2]
    assert abs(settled[2, 3] - top) < 0.002  # on the table, not sunk into it


@pytest.mark.parametrize("override, key", [
    ("object:\n  region_center: [1.2, -0.3]\n", "object.region_center"),  # off the table
    ("object:\n  region_center: [1.12, -0.3]\n  region_half_range: [0.05, 0.05]\n"
     "  table:\n    center: [1.1, -0.3]\n", "out of the camera's view"),
    ("arm:\n  initial_positions: [0.75, -0.3, 0.0, 1.3, 0.0, 0.5, 0.0]\n"
     "object:\n  region_center: [0.56, -0.3]\n  region_half_range: [0.05, 0.05]\n",
     "object.table.top_z"),  # the arm's start goes through the table
    ("object:\n  size: [0.1, 0.1, 0.12]\n  region_center: [0.84, -0.29]\n"
     "  region_half_range: [0.01, 0.01]\n",
     "object.region_center places the box inside the arm"),
])
def test_a_bad_placement_is_an_error_naming_the_file_and_the_key(tmp_path, override, key):
    path = tmp_path / "bad.yaml"
    path.write_text(f"base: {PUSH}\n{override}")
    with pytest.raises(ConfigError) as error:
        load_station_config(path)
    message = str(error.value)
    assert str(path) in message and key in message, message
