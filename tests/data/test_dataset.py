"""FramePairDataset: item keys, ground truth equal to the station's, splits, DataLoader."""


import h5py
import numpy as np
import pytest
import torch
from synthetic_data import tiny_config

from sepn_drake.data.collection import collect
from sepn_drake.data.dataset import SPLITS, FramePairDataset, trajectory_split
from sepn_drake.data.shards import ShardError
from sepn_drake.sim.ground_truth import visibility_mask
from sepn_drake.sim.resize import flow_from_part_moments, move_part_moments
from sepn_drake.sim.station import set_arm_positions

KEYS = {"points": ((3, 60, 80), torch.float32), "next_points": ((3, 60, 80), torch.float32),
        "control": ((7,), torch.float32), "joint_angles": ((7,), torch.float32),
        "next_joint_angles": ((7,), torch.float32), "flow": ((3, 60, 80), torch.float32),
        "visible": ((60, 80), torch.bool), "parts": ((60, 80), torch.int64),
        "poses": ((7, 4, 4), torch.float32), "next_poses": ((7, 4, 4), torch.float32)}


@pytest.fixture(scope="module")
def data_dir(sim_config, tmp_path_factory):
    config = tiny_config(sim_config, frames=6, trajectories=4, seed=11, sensor=True)
    out = tmp_path_factory.mktemp("pairs")
    collect(config, out, 48, show_progress=False)  # 2 shards, 8 trajectories
    return out


def test_items_have_the_trainers_keys_shapes_and_types(data_dir):
    ds = FramePairDataset(data_dir, split=None)
    assert len(ds) == 8 * (6 - 2)
    item = ds[len(ds) - 1]
    assert set(item) == set(KEYS)
    for key, (shape, dtype) in KEYS.items():
        assert tuple(item[key].shape) == shape and item[key].dtype == dtype, key
    assert ds.resolution == (60, 80) and ds.intrinsics.width == 80
    assert ds.metadata["step"] == 2 and ds.metadata["dt"] == pytest.approx(2 / 30)
    assert ds.metadata["part_names"] == ["s0", "s1", "e0", "e1", "w0", "w1", "w2"]
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_control_and_joint_angles_come_from_the_stored_positions(data_dir):
    ds = FramePairDataset(data_dir, split=None, step=3)
    index = 13
    key, t = ds.locate(index)
    shard, group = key.split("/")
    with h5py.File(data_dir / f"{shard}.h5", "r") as f:
        q = f[group]["position"][()]
    item = ds[index]
    np.testing.assert_allclose(item["joint_angles"], q[t], atol=1e-6)
    np.testing.assert_allclose(item["next_joint_angles"], q[t + 3], atol=1e-6)
    np.testing.assert_allclose(item["control"], (q[t + 3] - q[t]) / 0.1, rtol=1e-5, atol=1e-5)


def test_loader_ground_truth_equals_the_stations(data_dir, station):
    """Re-pose the station at the stored joint angles: its own point cloud, parts and link
    poses give the same flow and visibility as the loader's."""
    ds = FramePairDataset(data_dir, split=None)
    context = station.CreateDefaultContext()
    port = station.GetOutputPort
    checked_moving = 0
    for index in (3, 13, 22, 30):
        item = ds[index]
        key, t = ds.locate(index)
        shard, group = key.split("/")
        with h5py.File(data_dir / f"{shard}.h5", "r") as f:
            q = f[group]["position"][[t, t + ds.step]]  # float64 as stored
        frame = {}
        for name, q_k in zip(("t", "ts"), q):
            set_arm_positions(station, context, q_k)
            frame[name] = (port("camera.point_cloud_image").Eval(context).copy(),
                           port("camera.part_image").Eval(context).copy(),
                           port("baxter.link_poses_in_camera").Eval(context).copy(),
                           port("camera.part_moments").Eval(context).copy())
        (p_t, ids_t, X_t, m_t), (p_ts, ids_ts, X_ts, _) = frame["t"], frame["ts"]
        flow = flow_from_part_moments(m_t, X_t, X_ts)
        visible = visibility_mask(p_t, ids_t, flow, p_ts, ids_ts, ds.intrinsics)
        np.testing.assert_allclose(item["poses"], X_t, atol=1e-6)
        np.testing.assert_allclose(item["next_poses"], X_ts, atol=1e-6)
        np.testing.assert_array_equal(item["parts"], ids_t)
        np.testing.assert_allclose(item["points"], p_t, atol=1e-6)
        np.testing.assert_allclose(item["flow"], flow, atol=1e-5)
        assert (item["visible"].numpy() != visible).mean() < 0.002
        checked_moving += int(np.abs(flow).max() > 1e-3)
    assert checked_moving >= 2  # the check saw real motion, not only rest


def test_splits_are_disjoint_and_cover_every_trajectory(data_dir):
    everything = FramePairDataset(data_dir, split=None)
    keys = [set(FramePairDataset(data_dir, split=s).trajectory_keys) for s in SPLITS]
    assert keys[0].isdisjoint(keys[1]) and keys[0].isdisjoint(keys[2])
    assert keys[1].isdisjoint(keys[2])
    assert set.union(*keys) == set(everything.trajectory_keys)
    # The split of a trajectory depends on its name only, with the configured fractions.
    names = [f"shard-{i:05d}/trajectory_{j:04d}" for i in range(200) for j in range(4)]
    counts = [sum(trajectory_split(n) == s for n in names) / len(names) for s in SPLITS]
    np.testing.assert_allclose(counts, [0.7, 0.15, 0.15], atol=0.04)
    with pytest.raises(ValueError, match="split"):
        FramePairDataset(data_dir, split="validation")
    with pytest.raises(ShardError, match="'test' of .* holds no frame pairs"):
        FramePairDataset(data_dir, split="test", fractions=(0.5, 0.5, 0.0))


def test_works_with_dataloader_workers(data_dir):
    ds = FramePairDataset(data_dir, split=None)
    first = ds[0]  # files opened here must not be shared with the forked workers
    loader = torch.utils.data.DataLoader(ds, batch_size=4, num_workers=2, shuffle=True)
    batches = [b for _, b in zip(range(3), loader)]
    assert batches[0]["points"].shape == (4, 3, 60, 80)
    assert batches[0]["visible"].dtype == torch.bool
    again = next(iter(torch.utils.data.DataLoader(ds, batch_size=1, num_workers=1)))
    torch.testing.assert_close(again["flow"][0], first["flow"])
    torch.testing.assert_close(ds[0]["points"], first["points"])


def test_depth_noise_augmentation_is_repeatable_and_keeps_ground_truth(data_dir, sim_config):
    """Noisy pairs read the shards' noisy copy (noise drawn per sensor pixel, then resized)
    and a camera jitter; the flow stays the links' exact motion of the moved noisy points."""
    from sepn_drake.config import NoiseConfig

    no_jitter = NoiseConfig(enabled=True, camera_position_sigma=0.0, camera_rotation_sigma=0.0)
    clean = FramePairDataset(data_dir, split=None)
    noisy = FramePairDataset(data_dir, split=None, depth_noise=NoiseConfig(enabled=True),
                             noise_fraction=1.0, noise_seed=3)
    unjittered = FramePairDataset(data_dir, split=None, depth_noise=no_jitter,
                                  noise_fraction=1.0, noise_seed=3)
    half = FramePairDataset(data_dir, split=None, depth_noise=NoiseConfig(enabled=True),
                            noise_fraction=0.5, noise_seed=3)
    index = 5
    a, b, c, d = clean[index], noisy[index], noisy[index], unjittered[index]
    torch.testing.assert_close(b["points"], c["points"])  # the same noise on every load
    key, t = clean.locate(index)
    shard, group = key.split("/")
    with h5py.File(data_dir / f"{shard}.h5", "r") as f:
        stored = f[group]["noisy_points"][t]
        moments = f[group]["noisy_part_moments"][t]
    np.testing.assert_array_equal(d["points"].numpy(), stored)  # the recorded noisy copy
    has = (a["points"][2] > 0) & (d["points"][2] > 0)
    dz = (d["points"][2] - a["points"][2])[has]
    assert 1e-4 < dz.abs().median() < 1e-2  # millimetres of axial noise
    torch.testing.assert_close(b["control"], a["control"])
    # The camera jitter moves the points and the true link poses together, rigidly: a
    # pixel's point in its link's frame is where it was without the jitter.
    assert (b["poses"] - a["poses"]).abs().max() > 1e-4
    parts = d["parts"]
    for k in (1, 5):  # s0 and w0
        pixels = (parts == k) & (d["points"][2] > 0)
        assert pixels.sum() > 3

        def in_link(item, k=k, pixels=pixels):
            X = torch.linalg.inv(item["poses"][k - 1].double())
            p = item["points"][:, pixels].double()
            return X[:3, :3] @ p + X[:3, 3:]

        torch.testing.assert_close(in_link(b), in_link(d), atol=1e-5, rtol=0)
    # flow is still the links' exact motion of the (moved) noisy points
    X = (b["poses"][0].double() @ torch.linalg.inv(d["poses"][0].double())).numpy()
    expected = flow_from_part_moments(move_part_moments(X, moments), b["poses"].numpy(),
                                      b["next_poses"].numpy())
    np.testing.assert_allclose(b["flow"].numpy(), expected, atol=1e-5)
    n_noisy = sum(not torch.equal(half[i]["points"], clean[i]["points"]) for i in range(len(half)))
    assert 0.25 * len(half) < n_noisy < 0.75 * len(half)


def test_noise_augmentation_without_a_noisy_copy_is_refused(tmp_path, sim_config):
    from synthetic_data import write_shard

    from sepn_drake.config import NoiseConfig

    write_shard(tmp_path, 0, sim_config)
    with pytest.raises(ShardError, match="noisy_copy"):
        FramePairDataset(tmp_path, split=None, depth_noise=NoiseConfig(enabled=True),
                         noise_fraction=0.5)
