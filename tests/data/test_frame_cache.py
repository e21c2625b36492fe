"""The frame cache: the shards' values bit for bit, without inflating them; stale caches
refused; a failed build leaves nothing under the final name."""

import os

import numpy as np
import pytest
import torch
from synthetic_data import tiny_config

from sepn_drake.config import NoiseConfig
from sepn_drake.data import frame_cache
from sepn_drake.data.collection import collect
from sepn_drake.data.dataset import FramePairDataset
from sepn_drake.data.shards import ShardError, list_shards
from sepn_drake.sim.resize import dense_part_moments, sparse_part_moments


@pytest.fixture(scope="module")
def data_dir(sim_config, tmp_path_factory):
    config = tiny_config(sim_config, frames=6, trajectories=2, seed=13, sensor=True)
    config.recording.noisy_copy = True  # (sim.yaml's own): the cache holds the noisy arrays
    out = tmp_path_factory.mktemp("cache")
    collect(config, out, 24, show_progress=False)  # 2 shards, 4 trajectories
    return out


def test_sparse_moments_round_trip(rng, tmp_path):
    moments = rng.normal(size=(3, 7, 4, 5, 6)).astype(np.float32)
    moments *= rng.random((3, 7, 1, 5, 6)) < 0.2  # most (part, pixel) entries absent
    moments[1, 2, :, 0, 0] = [0.0, 0.5, 0.0, 0.0]  # a zero inside an entry is kept
    index, value, offset = sparse_part_moments(moments)
    assert offset[-1] == len(index) == len(value)
    assert len(index) < 0.3 * 3 * 7 * 5 * 6  # sparse
    for part, array in zip(("index", "value", "offset"), (index, value, offset), strict=True):
        np.save(tmp_path / f"m.{part}.npy", array)
    cached = frame_cache.SparseMoments(tmp_path, "m", moments.shape[1:])
    for t in range(3):
        np.testing.assert_array_equal(dense_part_moments(*cached.frame(t), cached.shape),
                                      moments[t])


def test_cached_items_equal_the_shards_bit_for_bit(data_dir):
    missing = sum(not frame_cache.is_current(p) for p in list_shards(data_dir))
    assert frame_cache.build(data_dir, progress=False) == missing
    assert frame_cache.build(data_dir, progress=False) == 0  # current: nothing to do
    assert all(frame_cache.is_current(p) for p in list_shards(data_dir))
    noise = NoiseConfig(enabled=True)
    plain = FramePairDataset(data_dir, split=None, depth_noise=noise, noise_fraction=0.5)
    cached = FramePairDataset(data_dir, split=None, depth_noise=noise, noise_fraction=0.5,
                              cache=True)
    assert len(plain) == len(cached) == 4 * 4
    for i in range(len(plain)):
        a, b = plain[i], cached[i]
        for key in a:
            assert torch.equal(a[key], b[key]), (i, key)
            assert b[key].numpy().flags.writeable, key  # its own array, not the memory map


def test_a_changed_shard_makes_its_cache_stale(data_dir):
    frame_cache.build(data_dir, progress=False)
    shard = list_shards(data_dir)[0]
    assert frame_cache.is_current(shard)
    stat = shard.stat()
    os.utime(shard, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1))
    try:
        assert not frame_cache.is_current(shard)
        with pytest.raises(ShardError, match="frame cache.*python -m sepn_drake.data.frame_cache"):
            FramePairDataset(data_dir, split=None, cache=True)
        assert frame_cache.main([str(data_dir), "--check"]) == 1
    finally:
        os.utime(shard, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert frame_cache.is_current(shard)


def test_a_failed_build_leaves_no_cache(data_dir, monkeypatch):
    frame_cache.build(data_dir, progress=False)  # whatever ran before in this process
    shard = list_shards(data_dir)[1]
    target = frame_cache.cache_path(shard)
    frame_cache.shutil.rmtree(target)

    def full_disk(path, array):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(frame_cache, "_save", full_disk)
    with pytest.raises(ShardError, match="No space left.*nothing was left"):
        frame_cache.build_shard(shard)
    assert not target.exists()
    assert not list(target.parent.glob("*.tmp-*"))
    monkeypatch.undo()
    assert frame_cache.build_shard(shard) and frame_cache.is_current(shard)


def test_the_shipped_recipe_reads_the_cache_and_trains_as_from_the_shards(data_dir, tmp_path):
    """configs/table1_sensor.yaml (the README's pipeline) reads the frame cache with a
    loader worker; the same batches give the same losses as the shards read in-process,
    to the last bit."""
    import csv

    from sepn_drake.config import REPO_ROOT
    from sepn_drake.learning.train_config import load_train_config
    from sepn_drake.learning.training import train

    recipe = load_train_config(REPO_ROOT / "configs" / "table1_sensor.yaml")
    assert recipe.data_cache and recipe.num_workers == 1
    frame_cache.build(data_dir, progress=False)
    losses = []
    for cache, workers in ((True, 1), (False, 0)):
        config = load_train_config(REPO_ROOT / "configs" / "table1_sensor.yaml")
        config.data_cache, config.num_workers = cache, workers
        data = FramePairDataset(data_dir, split=None, depth_noise=config.depth_noise,
                                noise_fraction=config.depth_noise_fraction,
                                noise_seed=config.seed, cache=cache)
        config.model.height, config.model.width = data.resolution
        config.iterations, config.batch_size, config.log_every = 3, 2, 1
        config.val_every = config.checkpoint_every = 3
        config.val_batches, config.min_moving = 1, 10
        out = tmp_path / f"cache{cache}"
        train(config, data, FramePairDataset(data_dir, split=None, cache=cache), out,
              progress=False)
        with open(out / "train_log.csv", newline="") as f:
            losses.append([(r["loss"], r["loss_3d"], r["loss_pose"]) for r in csv.DictReader(f)])
    assert len(losses[0]) == 3 and losses[0] == losses[1]
