"""Recording and shards: determinism, atomic writes, resume, kill -9, --verify, bad input."""

import copy
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from scripts_in_process import run_script
from synthetic_data import tiny_config

from sepn_drake.config import REPO_ROOT, dump_yaml
from sepn_drake.data.collection import collect, parse_shard_spec
from sepn_drake.data.dataset import FramePairDataset
from sepn_drake.data.recorder import Recorder
from sepn_drake.data.shards import (
    FRAME_DATASETS,
    ShardError,
    num_shards,
    read_metadata,
    shard_name,
    verify,
    verify_shard,
)

SCRIPT = REPO_ROOT / "scripts" / "collect_data.py"


@pytest.fixture(scope="module")
def recorder(sim_config):
    return Recorder(tiny_config(sim_config, sensor=True))


def _contents(path):
    out = {}
    with h5py.File(path, "r") as f:
        out["attrs"] = {k: np.asarray(v).tolist() for k, v in f.attrs.items()}
        for name in f:
            out[name + "/attrs"] = {k: np.asarray(v).tolist() for k, v in f[name].attrs.items()}
            for d in f[name]:
                out[f"{name}/{d}"] = f[name][d][()]
    return out


def _assert_same(a, b):
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        else:
            assert a[key] == b[key], key


def test_same_seed_gives_identical_shard(sim_config, tmp_path):
    recorder = Recorder(tiny_config(sim_config, frames=4, trajectories=1, sensor=True))
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    recorder.record_shard(1, tmp_path / "a")
    recorder.record_shard(0, tmp_path / "b")  # another shard between: no state carries over
    recorder.record_shard(1, tmp_path / "b")
    a = _contents(tmp_path / "a" / shard_name(1))
    _assert_same(a, _contents(tmp_path / "b" / shard_name(1)))
    other = _contents(tmp_path / "b" / shard_name(0))
    assert not np.array_equal(a["trajectory_0000/position"], other["trajectory_0000/position"])
    assert sorted(os.listdir(tmp_path / "a")) == [shard_name(1)]  # no temp file left


def test_shard_contents_and_tracking(recorder, tmp_path):
    recorder.record_shard(0, tmp_path)
    path = tmp_path / shard_name(0)
    meta = read_metadata(path)
    assert meta["complete"] and meta["resolution"].tolist() == [60, 80]
    assert meta["trajectories"] == {"trajectory_0000": 12, "trajectory_0001": 12}
    assert "recording:" in meta["config_yaml"] and meta["package_version"]
    with h5py.File(path, "r") as f:
        g = f["trajectory_0000"]
        noisy = {"noisy_points", "noisy_parts", "noisy_part_moments"}
        assert set(g) == set(FRAME_DATASETS) | noisy and meta["noisy_copy"]
        assert g["points"].dtype == np.float32 and g["points"].compression == "gzip"
        assert g["points"].chunks == (1, 3, 60, 80) and g["points"].fletcher32
        assert g["part_moments"].shape == (12, 7, 4, 60, 80)
        assert json.loads(meta["sensor_intrinsics"])["width"] == 320
        np.testing.assert_allclose(np.diff(g["time"][()]), 1 / 30, atol=1e-9)
        qc, u = g["position_commanded"][()], g["command"][()]
        # The integrator turns each frame's command into the next commanded position
        # (to within two 2 ms integrator steps: frames fall between the integrator's ticks).
        np.testing.assert_allclose(np.diff(qc, axis=0), u[:-1] / 30,
                                   atol=np.abs(u).max() * 2 * 0.002 + 1e-9)
        assert np.abs(u).max() > 0.01  # it moves
        parts = g["parts"][()]
        assert set(np.unique(parts)) >= {0, 1, 7}


def test_shard_spec_and_torchrun_env():
    assert parse_shard_spec("2/4") == (2, 4)
    assert parse_shard_spec(None, env={}) == (0, 1)
    assert parse_shard_spec(None, env={"RANK": "3", "WORLD_SIZE": "8"}) == (3, 8)
    with pytest.raises(ValueError, match="i/n"):
        parse_shard_spec("2-4")
    with pytest.raises(ValueError, match="0 <= i < n"):
        parse_shard_spec("4/4")


def test_collect_resumes_and_splits_across_processes(sim_config, tmp_path):
    config = tiny_config(sim_config, frames=6)
    assert num_shards(config, 30) == 3
    first = collect(config, tmp_path, 30, shard=(1, 2), show_progress=False)
    assert first.shards == [1] and first.recorded == [1]
    mtime = (tmp_path / shard_name(1)).stat().st_mtime_ns
    rest = collect(config, tmp_path, 30, shard=(0, 1), show_progress=False)
    assert rest.recorded == [0, 2] and rest.frames_recorded == 24
    again = collect(config, tmp_path, 30, show_progress=False)
    assert again.recorded == [] and (tmp_path / shard_name(1)).stat().st_mtime_ns == mtime
    assert verify(tmp_path) == {}
    other = tiny_config(sim_config, frames=6, seed=99)
    with pytest.raises(ShardError, match="different config"):
        collect(other, tmp_path, 30, show_progress=False)


def test_full_disk_loses_only_the_shard_in_progress(sim_config, tmp_path):
    """A real write failure: the file-size limit (RLIMIT_FSIZE) makes the shard's write fail
    with EFBIG as a full disk fails with ENOSPC."""
    cfg = _write_config(tiny_config(sim_config, frames=10), tmp_path / "c.yaml")
    out = tmp_path / "data"
    args = ["--config", cfg, "--out", out, "--no-progress", "--frames"]
    command = [sys.executable, str(SCRIPT), *map(str, args)]
    first = run_script("collect_data.py", *args, "20")
    assert first.returncode == 0, first.stderr
    size = (out / shard_name(0)).stat().st_size

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (size // 2, size // 2))

    full = subprocess.run(command + ["40"], capture_output=True, text=True, timeout=120,
                          preexec_fn=small_files)
    assert full.returncode == 2
    assert full.stderr.strip().splitlines()[-1] == (
        f"collect_data.py: error: Writing {out / shard_name(1)} failed ([Errno 27] File too "
        f"large): nothing partial is left and {shard_name(1)} was not written; the finished "
        "shards are kept. The file is over a size limit (of the file system, or the "
        "process's ulimit -f): raise it and rerun the same command to record only the shards "
        "left.")
    assert sorted(p.name for p in out.iterdir()) == ["collection.lock", "collection.yaml",
                                                     shard_name(0)]
    assert verify(out) == {}
    again = run_script("collect_data.py", *args, "40")  # the limit was the process's own
    assert again.returncode == 0 and "1 recorded now" in again.stdout


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _flip_depth_chunk(path):
    with h5py.File(path, "r") as f:
        offset = f["trajectory_0001/points"].id.get_chunk_info(3).byte_offset
    with open(path, "r+b") as fh:
        fh.seek(offset + 10)
        byte = fh.read(1)
        fh.seek(offset + 10)
        fh.write(bytes([byte[0] ^ 0xFF]))


def test_verify_and_loader_name_bad_shards(sim_config, tmp_path):
    config = tiny_config(sim_config, frames=6)
    collect(config, tmp_path, 36, show_progress=False)
    truncated, flipped = tmp_path / shard_name(1), tmp_path / shard_name(2)
    _truncate(truncated)
    _flip_depth_chunk(flipped)
    assert verify_shard(tmp_path / shard_name(0)) is None
    bad = verify(tmp_path)
    assert set(bad) == {truncated, flipped}
    assert "truncated or corrupt" in bad[truncated]

    with pytest.raises(ShardError, match=str(truncated)):
        FramePairDataset(tmp_path, split=None)
    with pytest.warns(UserWarning, match="Skipping bad shard"):
        ds = FramePairDataset(tmp_path, split=None, skip_bad=True)
    assert str(truncated) not in ds.metadata["shards"]
    # The flipped chunk passes the metadata check but fails its checksum on reading.
    with pytest.raises(ShardError, match="corrupt"):
        for i in range(len(ds)):
            ds[i]

    result = run_script("collect_data.py", "--out", tmp_path, "--verify")
    assert result.returncode == 1
    assert f"BAD {truncated}" in result.stdout and f"BAD {flipped}" in result.stdout
    assert "1 of 3 shards good" in result.stdout


def test_mixed_resolutions_are_refused(sim_config, tmp_path):
    config = tiny_config(sim_config, frames=4, trajectories=1)
    Recorder(config).record_shard(0, tmp_path)
    small = copy.deepcopy(config)
    small.camera.width, small.camera.height = 40, 30
    Recorder(small).record_shard(1, tmp_path)
    with pytest.raises(ShardError, match="resolution"):
        FramePairDataset(tmp_path, split=None)
    assert tmp_path in verify(tmp_path)


def _write_config(config, path):
    path.write_text(dump_yaml(config))
    return path


def test_collect_script_smoke(sim_config, tmp_path):
    config = tiny_config(sim_config, frames=5)
    cfg = _write_config(config, tmp_path / "tiny.yaml")
    out = tmp_path / "data"
    run = ["--config", cfg, "--out", out]
    result = run_script("collect_data.py", *run, "--frames", "20", "--workers", "2")
    assert result.returncode == 0, result.stderr
    assert "frame/s" in result.stderr  # the progress bar shows the rate
    assert sorted(p.name for p in out.glob("shard-*")) == [shard_name(0), shard_name(1)]
    # A worker process records the same data as this process does.
    (tmp_path / "here").mkdir()
    Recorder(config).record_shard(1, tmp_path / "here")
    _assert_same(_contents(out / shard_name(1)), _contents(tmp_path / "here" / shard_name(1)))
    verified = run_script("collect_data.py", "--out", out, "--verify")
    assert verified.returncode == 0 and "2 of 2 shards good" in verified.stdout
    bad = run_script("collect_data.py", *run, "--frames", "0")
    assert bad.returncode == 2 and "--frames must be positive" in bad.stderr


def _children(pid):
    children = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            children.append(int(stat.parent.name))
    return children


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _wait_for_first_shard(process, out, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline and not list(out.glob("shard-*.h5")):
        assert process.poll() is None, "collection ended before it could be interrupted"
        time.sleep(0.05)
    time.sleep(0.3)  # into the next shards
    assert process.poll() is None, "collection ended before it could be interrupted"


def test_interrupted_collection_resumes_to_the_same_data(sim_config, tmp_path, monkeypatch):
    """The fast form of the kill -9 tests below (marked slow), in this process: stopped in
    its second shard, a collection keeps the first whole and leaves no partial file; the
    rerun deletes a stale partial file and records the rest, bit-identical to an
    uninterrupted collection."""
    config = tiny_config(sim_config, frames=4, trajectories=1)
    out, whole = tmp_path / "interrupted", tmp_path / "whole"
    record = Recorder.record_trajectory
    calls = []

    def stop_in_the_second_shard(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return record(self, *args, **kwargs)

    monkeypatch.setattr(Recorder, "record_trajectory", stop_in_the_second_shard)
    with pytest.raises(KeyboardInterrupt):
        collect(config, out, 12, show_progress=False)
    monkeypatch.undo()
    assert sorted(p.name for p in out.glob("shard-*")) == [shard_name(0)]
    assert verify(out) == {}
    (out / f"{shard_name(2)}.partial-99999").write_bytes(b"half a shard")  # as kill -9 leaves
    resumed = collect(config, out, 12, show_progress=False)
    assert resumed.recorded == [1, 2] and not list(out.glob("*.partial-*"))
    collect(config, whole, 12, show_progress=False)
    for i in range(3):
        _assert_same(_contents(out / shard_name(i)), _contents(whole / shard_name(i)))


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_killed_collection_resumes_without_corruption(sim_config, tmp_path, workers):
    """kill -9 in the middle of a shard, then the same command completes the collection."""
    cfg = _write_config(tiny_config(sim_config, frames=30, trajectories=2), tmp_path / "c.yaml")
    out = tmp_path / "data"
    shards = 3 * workers
    command = [sys.executable, str(SCRIPT), "--config", str(cfg), "--out", str(out),
               "--frames", str(60 * shards), "--workers", str(workers), "--no-progress"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for_first_shard(process, out)
        workers_pids = _children(process.pid) if workers > 1 else []
        assert len(workers_pids) >= (workers if workers > 1 else 0)
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait()
    # Orphaned workers notice that the collector is gone and stop.
    deadline = time.time() + 30
    while any(_alive(p) for p in workers_pids) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers_pids)
    kept = sorted(p.name for p in out.glob("shard-*.h5"))
    assert 0 < len(kept) < shards
    assert verify(out) == {}  # every shard under its final name is whole
    (out / f"{shard_name(shards - 1)}.partial-99999").write_bytes(b"half a shard")
    resumed = subprocess.run(command, capture_output=True, text=True, timeout=180)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{shards - len(kept)} recorded now" in resumed.stdout
    assert verify(out) == {}
    assert sorted(p.name for p in out.iterdir()) == ["collection.lock", "collection.yaml"] + [
        shard_name(i) for i in range(shards)]  # the stale partial file is gone


@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_leaves_no_partial_shard(sim_config, tmp_path, workers):
    cfg = _write_config(tiny_config(sim_config, frames=8, trajectories=2), tmp_path / "c.yaml")
    out = tmp_path / "data"
    process = subprocess.Popen(
        [sys.executable, str(SCRIPT), "--config", str(cfg), "--out", str(out), "--frames",
         "1600", "--workers", str(workers), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # A shell that runs pytest in the background starts it with SIGINT ignored, and a
        # child inherits that: restore the default so Ctrl-C reaches the collector.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # 100 shards: on a fast machine 10 could all finish before the signal lands.
    _wait_for_first_shard(process, out)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert "rerun the same command to resume" in stderr
    assert not list(out.glob("*.partial-*"))
    assert 0 < len(list(out.glob("shard-*.h5"))) < 100
    assert verify(out) == {}  # whatever finished is whole
