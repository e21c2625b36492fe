"""Recording an object scene: pushes, the box's pose and motion in the shards, frame pairs."""

import json

import h5py
import numpy as np
import pytest
from synthetic_data import tiny_config

from sepn_drake.config import DIAGRAMS_DIR, load_station_config
from sepn_drake.data.dataset import FramePairDataset
from sepn_drake.data.recorder import Recorder, object_moved
from sepn_drake.data.shards import verify
from sepn_drake.sim import object_scene
from sepn_drake.sim.ground_truth import OBJECT_PART


@pytest.fixture(scope="module")
def push_shard(tmp_path_factory):
    config = tiny_config(load_station_config(DIAGRAMS_DIR / "push.yaml"), frames=90,
                         trajectories=1, seed=1)
    config.object.push_fraction = 1.0  # every motion a push, where IK finds one
    out = tmp_path_factory.mktemp("push")
    Recorder(config).record_shard(0, out)
    return config, out


def test_a_push_recording_holds_the_box_and_moves_it(push_shard):
    config, out = push_shard
    assert verify(out) == {}
    with h5py.File(out / "shard-00000.h5") as f:
        g = f["trajectory_0000"]
        moved, poses = g["object_moved"][()], g["object_pose"][()]
        kinds = [m["kind"] for m in json.loads(g.attrs["motions"])]
        assert g["part_moments"].shape[1] == OBJECT_PART
        assert (g["parts"][()] == OBJECT_PART).any(axis=(1, 2)).all()  # always in view
    assert "push" in kinds
    assert moved.any() and not moved.all()
    np.testing.assert_array_equal(moved, object_moved(poses, config.object))
    # The box was pushed: it ends elsewhere than it started.
    distance, _ = object_scene.planar_error(poses[0], poses[-1])
    assert distance > 0.01


def test_frame_pairs_carry_the_box_as_the_last_part(push_shard):
    _, out = push_shard
    dataset = FramePairDataset(out, split=None, step=2)
    item = dataset[len(dataset) // 2]
    assert item["poses"].shape == (OBJECT_PART, 4, 4)
    with h5py.File(out / "shard-00000.h5") as f:
        t = len(dataset) // 2  # the one trajectory's frame t
        stored = f["trajectory_0000"]["object_pose"][t]
    # The label is the stored pose among the square box's four turns, its x axis nearest
    # the camera's.
    label = item["poses"][-1].numpy()
    np.testing.assert_allclose(label, object_scene.canonical_pose(stored, 4), atol=1e-6)
    assert label[0, 0] >= np.cos(np.pi / 4) - 1e-6
    # Where the box moves, its pixels' flow is the box's motion (non-zero).
    moving = [i for i in range(len(dataset)) if
              (dataset[i]["flow"][:, dataset[i]["parts"] == OBJECT_PART].abs().sum() > 0)]
    assert moving
