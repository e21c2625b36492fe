"""Bad inputs and faults (issue 12, docs/reliability.md): each is refused with an error that
names the file, the key or task, and the fix; nothing is lost, nothing runs from a file."""

import copy
import io
import os
import resource
import subprocess
import sys
import time
import zipfile

import pytest
import torch
from scripts_in_process import run_script
from small_disk import error_line
from synthetic_data import SyntheticPairs, write_shard

from sepn_drake.config import REPO_ROOT, ConfigError, StationConfig, dump_yaml, load_yaml
from sepn_drake.data.collection import ShardLocks, ViewError, collect
from sepn_drake.data.dataset import FramePairDataset
from sepn_drake.data.shards import ShardError, shard_name, verify
from sepn_drake.experiments.closed_loop import load_servo_model
from sepn_drake.experiments.tasks import check_task
from sepn_drake.files import WriteError
from sepn_drake.learning.checkpoints import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    export_checkpoint,
    load_checkpoint,
    load_model,
)
from sepn_drake.learning.models import ModelConfig
from sepn_drake.learning.train_config import TrainConfig, load_train_config
from sepn_drake.learning.train_logs import CsvLog
from sepn_drake.learning.training import train
from sepn_drake.task_set import ServoTask, TaskError, load_tasks

# Configs ------------------------------------------------------------------------------------


@pytest.mark.parametrize("text,key,says", [
    ('camera:\n  width: "eighty"\n', "camera.width", "must be an integer, got 'eighty'"),
    ("camera:\n  position: [0.5, x, 0.1]\n", r"camera.position\[1\]", "must be a number"),
    ("noise:\n  enabled: maybe\n", "noise.enabled", "must be true or false"),
    ("camera:\n  width: 80.5\n", "camera.width", "must be an integer, got 80.5"),
    ("camera: [1, 2]\n", "camera", "must be a mapping of CameraConfig"),
    ("camera:\n  widht: 80\n", "camera.widht", "is not a setting of CameraConfig"),
])
def test_config_type_errors_name_the_key_and_the_file(tmp_path, text, key, says):
    path = tmp_path / "station.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=f"{path}: {key} {says}"):
        load_yaml(path, StationConfig)


@pytest.mark.parametrize("value", [".nan", "nan", ".inf", "-.inf", "-inf"])
def test_non_finite_config_numbers_are_refused(tmp_path, value):
    path = tmp_path / "station.yaml"
    path.write_text(f"arm:\n  initial_positions: [0.75, {value}, 0, 1.3, 0, 0.5, 0]\n")
    with pytest.raises(ConfigError, match=rf"{path}: arm.initial_positions\[1\] is .* finite"):
        load_yaml(path, StationConfig)
    path.write_text(f"model:\n  nominal_positions:\n    right_s0: {value}\n")
    with pytest.raises(ConfigError, match="model.nominal_positions.right_s0 is"):
        load_yaml(path, StationConfig)


def test_training_config_override_errors_name_the_override(tmp_path):
    """A training config holds only what it changes from its base: (train_cpu.yaml here):
    the error names the override file, not the base."""
    path = tmp_path / "mine.yaml"
    path.write_text(f"base: {REPO_ROOT / 'configs' / 'train_cpu.yaml'}\nlearning_rate: .nan\n")
    with pytest.raises(ConfigError, match=f"{path}: learning_rate is"):
        load_train_config(path)
    path.write_text("model:\n  height: sixty\n")
    with pytest.raises(ConfigError, match=f"{path}: model.height must be an integer"):
        load_train_config(path)
    path.write_text("batch_size: 8\n")
    assert load_train_config(path).batch_size == 8
    assert isinstance(load_yaml(REPO_ROOT / "configs" / "train_cpu.yaml", TrainConfig),
                      TrainConfig)


def test_configs_chain_through_base_to_any_depth(tmp_path):
    """base: is relative to the file naming it; a base's base applies too, the nearer file
    winning; a missing base and a cycle are errors naming both files."""
    (tmp_path / "sub").mkdir()
    (tmp_path / "root.yaml").write_text(f"base: {REPO_ROOT / 'configs' / 'train_cpu.yaml'}\n"
                                        "iterations: 300\nbatch_size: 4\n")
    (tmp_path / "sub" / "middle.yaml").write_text("base: ../root.yaml\nbatch_size: 6\n"
                                                  "model:\n  height: 120\n")
    leaf = tmp_path / "sub" / "leaf.yaml"
    leaf.write_text("# a comment first\nbase: middle.yaml\nmodel:\n  width: 160\n")
    config = load_train_config(leaf)
    cpu = load_train_config(REPO_ROOT / "configs" / "train_cpu.yaml")
    assert (config.iterations, config.batch_size) == (300, 6)
    assert (config.model.height, config.model.width) == (120, 160)
    assert config.learning_rate == cpu.learning_rate != TrainConfig().learning_rate
    assert load_train_config(tmp_path / "sub" / "middle.yaml").model.width == cpu.model.width

    (tmp_path / "sub" / "middle.yaml").write_text("base: gone.yaml\n")
    with pytest.raises(ConfigError, match=rf"{tmp_path / 'sub' / 'middle.yaml'}: its base: "
                                          rf"{tmp_path / 'sub' / 'gone.yaml'} does not exist"):
        load_train_config(leaf)
    (tmp_path / "sub" / "middle.yaml").write_text("base: leaf.yaml\nbatch_size: 6\n")
    with pytest.raises(ConfigError, match=r"middle\.yaml: base: .*leaf\.yaml makes a cycle "
                                          r"\(.*leaf\.yaml -> .*middle\.yaml -> .*leaf\.yaml\)"):
        load_train_config(leaf)
    (tmp_path / "sub" / "middle.yaml").write_text("base: [root.yaml]\n")
    with pytest.raises(ConfigError, match="base must be a file name"):
        load_train_config(leaf)


def test_broken_yaml_and_empty_files_name_the_file(tmp_path):
    path = tmp_path / "station.yaml"
    path.write_text("camera: [\n")
    with pytest.raises(ConfigError, match=f"{path} is not valid YAML"):
        load_yaml(path, StationConfig)
    path.write_text("")
    with pytest.raises(ConfigError, match=f"{path}: the document must be a mapping"):
        load_yaml(path, StationConfig)


# Tasks --------------------------------------------------------------------------------------

NAN_TASKS = """tasks:
- name: reach
  start: [0.75, -0.3, 0, 1.3, 0, 0.5, 0]
  goal: [0.85, -0.2, 0.1, 1.2, 0.1, 0.4, 0.1]
- name: broken
  start: [0.75, .nan, 0, 1.3, 0, 0.5, 0]
  goal: [0.85, -0.2, 0.1, 1.2, 0.1, 0.4, 0.1]
"""


def test_nan_in_a_task_names_the_task_and_the_file(tmp_path, station):
    path = tmp_path / "tasks.yaml"
    path.write_text(NAN_TASKS)
    with pytest.raises(ConfigError, match=rf"{path}: tasks\[1\] \(broken\).start\[1\] is nan"):
        load_tasks(path)
    # A task made in code is checked before Drake sees it (SetPositions would fail inside).
    start = [0.75, -0.3, 0, 1.3, 0, 0.5, 0]
    with pytest.raises(TaskError, match="mine: goal right_e0 is inf"):
        check_task(station, ServoTask("mine", start, [0.75, -0.3, float("inf"), 1.3, 0, 0.5, 0]))


def test_build_and_sim_names_a_nan_task_without_a_traceback(tmp_path):
    path = tmp_path / "tasks.yaml"
    path.write_text(NAN_TASKS)
    proc = run_script("build_and_sim.py", "--model", "oracle", "--tasks", path, "--task", "1",
                      "--out", tmp_path / "out", "--no-replay")
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert f"build_and_sim.py: error: Config file {path}: tasks[1] (broken)" in proc.stderr


# Checkpoints --------------------------------------------------------------------------------

SHIPPED = REPO_ROOT / "models" / "checkpoints"


def _flip_a_weight(good: bytes, path):
    """A byte of the largest tensor record flipped: torch.load alone reads it silently."""
    with zipfile.ZipFile(io.BytesIO(good)) as archive:
        info = max(archive.infolist(), key=lambda i: i.file_size)
    data = bytearray(good)
    at = info.header_offset  # a local file header: 30 bytes, then the name and extra field
    name_length = int.from_bytes(data[at + 26:at + 28], "little")
    extra_length = int.from_bytes(data[at + 28:at + 30], "little")
    data[at + 30 + name_length + extra_length + info.file_size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


class _Payload:
    """Unpickled in full, this creates a file: what a shared checkpoint could do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def torch_saved(value) -> bytes:
    buffer = io.BytesIO()
    torch.save(value, buffer)
    return buffer.getvalue()


def _garble_pickle(archive: bytes, path):
    """``archive`` with its pickle (data.pkl) replaced by bytes that are none, rewritten
    with their CRCs: past the archive check, a corrupt pickle."""
    with zipfile.ZipFile(io.BytesIO(archive)) as src, zipfile.ZipFile(path, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.endswith("/data.pkl"):
                data = b"\x80\x02" + bytes(range(171, 255))
            dst.writestr(info, data)


def _bad_checkpoint(tmp_path, fault):
    good = (SHIPPED / "sepn_cpu_60x80.pt").read_bytes()
    path = tmp_path / f"{fault}.pt"
    if fault == "random bytes":
        path.write_bytes(os.urandom(len(good) // 10))
    elif fault == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif fault == "empty":
        path.write_bytes(b"")
    elif fault == "flipped byte":
        _flip_a_weight(good, path)
    elif fault == "code":
        torch.save({"format": CHECKPOINT_FORMAT, "model": _Payload(tmp_path / "ran")}, path)
    elif fault == "a class":  # a dataclass of the package's own, not a plain dict
        torch.save({"format": CHECKPOINT_FORMAT, "model_config": ModelConfig()}, path)
    elif fault == "a function":  # of a module torch blocks outright (os.system is posix's)
        torch.save({"format": CHECKPOINT_FORMAT, "model": os.system}, path)
    elif fault == "a garbled pickle":  # a whole archive (its CRCs agree) of no pickle
        _garble_pickle(torch_saved({"format": CHECKPOINT_FORMAT}), path)
    elif fault == "not a checkpoint":
        torch.save({"weights": torch.zeros(3)}, path)
    return path


@pytest.mark.parametrize("fault,says", [
    ("random bytes", "is not a whole PyTorch checkpoint archive"),
    ("truncated", "is not a whole PyTorch checkpoint archive"),
    ("empty", "is not a whole PyTorch checkpoint archive"),
    ("flipped byte", "is corrupt: its record .* fails its checksum"),
    ("code", r"holds code \(io.open\), not only weights and plain metadata: it will not be "
             "loaded, since loading it could run that code"),
    ("a class", r"holds code \(sepn_drake.learning.models.ModelConfig\), .* will not be loaded"),
    ("a function", r"holds code \(posix.system\), .* will not be loaded"),
    ("a garbled pickle", r"cannot be unpickled: it is corrupt \(Unsupported operand"),
    ("not a checkpoint", "is not a sepn_drake checkpoint"),
    ("missing", "does not exist"),
])
def test_bad_checkpoints_give_one_error_naming_the_file(tmp_path, fault, says):
    path = _bad_checkpoint(tmp_path, fault)
    with pytest.raises(CheckpointError, match=f"{path} {says}") as refused:
        load_model(path)
    assert "weights_only" not in str(refused.value)  # torch's advice to unpickle in full
    if fault != "missing":  # servoing reads the file once, with the same error
        with pytest.raises(CheckpointError, match=str(path)):
            load_servo_model(str(path), StationConfig())
    assert not (tmp_path / "ran").exists()  # nothing in the file was run


def test_shipped_checkpoints_hold_only_weights_and_plain_metadata():
    paths = sorted(SHIPPED.rglob("*.pt"))
    readme = (SHIPPED / "README.md").read_text()
    # Each documented by its path in models/checkpoints/.
    assert len(paths) >= 4 and all(f"`{p.relative_to(SHIPPED)}`" in readme for p in paths)
    for path in paths:
        checkpoint = torch.load(path, weights_only=True)  # no allowlist at all
        assert "optimizer" not in checkpoint
        if path.parent.name == "goal_relative":  # the estimator's own loop wrote it
            continue
        model, checkpoint = load_model(path)
        assert checkpoint["exported_from"]["iteration"]


def _tiny_train_config(**kw):
    base = dict(model=ModelConfig(kind="sepn", height=32, width=32), iterations=4,
                batch_size=4, learning_rate=1e-3, val_every=4, val_batches=1,
                checkpoint_every=2, log_every=1, min_moving=10, threads=1)
    return TrainConfig(**{**base, **kw})


def test_new_checkpoints_load_with_weights_only_and_export_plain(tmp_path):
    train(_tiny_train_config(), SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path,
          progress=False)
    for name in ("last.pt", "best.pt"):  # random states, optimizer and all
        torch.load(tmp_path / name, weights_only=True)
    exported = export_checkpoint(tmp_path / "last.pt", tmp_path / "shipped.pt")
    checkpoint = torch.load(exported, weights_only=True)
    assert not {"optimizer", "scheduler", "rng"} & set(checkpoint)
    assert type(checkpoint["torch_version"]) is str
    model, _ = load_model(exported)
    for key, value in torch.load(tmp_path / "last.pt", weights_only=True)["model"].items():
        assert torch.equal(model.state_dict()[key], value), key


@pytest.mark.parametrize("fault", ["random bytes", "truncated"])
def test_resuming_from_a_bad_last_checkpoint_names_it(tmp_path, fault):
    (tmp_path / "last.pt").write_bytes(_bad_checkpoint(tmp_path, fault).read_bytes())
    with pytest.raises(CheckpointError, match=f"{tmp_path / 'last.pt'} is not a whole"):
        train(_tiny_train_config(), SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path,
              progress=False)


def test_full_disk_while_checkpointing_keeps_the_last_good_one(tmp_path):
    """A real write failure: the file-size limit (RLIMIT_FSIZE) makes the checkpoint's write
    fail with EFBIG as a full disk fails with ENOSPC. The previous last.pt stays whole, no
    temporary file is left, and the rerun resumes from it onto the uninterrupted curve."""
    def run(out, iterations):
        return train(_tiny_train_config(iterations=iterations), SyntheticPairs(16),
                     SyntheticPairs(8, seed=1), out, progress=False)

    for out in ("whole", "run"):  # the same history: 2 iterations, then 2 more
        run(tmp_path / out, 2)
    run(tmp_path / "whole", 4)
    size = (tmp_path / "run" / "last.pt").stat().st_size
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (size // 2, hard))
    try:
        with pytest.raises(CheckpointError, match=r"Writing .*/last\.pt failed \(\[Errno 27\] "
                           r"File too large\): nothing partial is left and last\.pt still "
                           r"holds what it held before; the other checkpoints are kept\. The "
                           r"file is over a size limit .*: raise it and rerun the same command "
                           r"\(a run resumes from its last\.pt\)\."):
            run(tmp_path / "run", 4)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert not list((tmp_path / "run").glob("*.tmp"))
    assert load_checkpoint(tmp_path / "run" / "last.pt")["iteration"] == 2
    resumed = run(tmp_path / "run", 4)
    assert resumed.iteration == 4
    whole = load_checkpoint(tmp_path / "whole" / "last.pt")["model"]
    for key, value in load_checkpoint(tmp_path / "run" / "last.pt")["model"].items():
        assert torch.equal(value, whole[key]), key


def test_a_full_disk_leaves_the_training_logs_whole(small_disk):
    """On a disk that fills for real (a tmpfs): a log row that does not fit is a WriteError
    naming the log, which keeps every whole row and no torn one; rewriting the log on
    resume fails before touching it."""
    path = small_disk.path / "train_log.csv"
    log = CsvLog(path, ["iteration", "loss"], None)
    small_disk.fill()
    with pytest.raises(WriteError, match="No space left on device") as failed:
        for i in range(4096):  # rows of 104 bytes: one ends past the page that has room
            log.write({"iteration": f"{i:04d}", "loss": "x" * 97})
    assert failed.value.filename == str(path)
    text = path.read_text()
    rows = text.splitlines()[1:]
    assert rows and text.endswith("\n")
    assert rows == [f"{i:04d},{'x' * 97}" for i in range(len(rows))]
    with pytest.raises(WriteError):
        CsvLog(path, ["iteration", "loss"], keep_until=len(rows) // 2)
    assert path.read_text() == text and not list(small_disk.path.glob("*.tmp"))


def test_build_and_sim_names_a_bad_checkpoint_without_a_traceback(tmp_path):
    path = _bad_checkpoint(tmp_path, "random bytes")
    proc = run_script("build_and_sim.py", "--model", path, "--out", tmp_path / "out",
                      "--no-replay")
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert f"build_and_sim.py: error: checkpoint {path} is not a whole" in proc.stderr


# Shards and collections ---------------------------------------------------------------------

COLLECT = REPO_ROOT / "scripts" / "collect_data.py"


def small_config(sim_config, **camera):
    """A tiny collection, one ray a pixel and no noisy copy (quick; the faults tried here
    do not depend on the sensor)."""
    config = copy.deepcopy(sim_config)
    config.recording.trajectory_frames, config.recording.trajectories_per_shard = 5, 1
    config.camera.sensor_width = config.camera.sensor_height = 0
    config.recording.noisy_copy = False
    for key, value in camera.items():
        setattr(config.camera, key, value)
    return config


def test_a_camera_pointing_away_is_refused_before_recording(sim_config, tmp_path):
    away = small_config(sim_config, target=[0.55, -3.0, 0.15])  # the camera
    with pytest.raises(ViewError, match=r"sees too little of the arm at the reset pose "
                       r"\(sampling.center\): 0.0% of the image is arm .*camera.target"):
        collect(away, tmp_path / "away", 10, show_progress=False)
    assert not list((tmp_path / "away").glob("shard-*"))
    zoomed = small_config(sim_config, target=[0.8, -0.26, 0.15],
                          reference_focal=1.5 * sim_config.camera.reference_focal)
    with pytest.raises(ViewError, match=r"link\(s\) s0, s1, e0 have fewer than 5 pixels"):
        collect(zoomed, tmp_path / "zoomed", 10, show_progress=False)


def test_collect_script_names_the_config_of_a_camera_pointing_away(sim_config, tmp_path):
    path = tmp_path / "away.yaml"
    path.write_text(dump_yaml(small_config(sim_config, target=[0.55, -3.0, 0.15])))
    proc = run_script("collect_data.py", "--config", path, "--out", tmp_path / "data",
                      "--frames", "10", "--no-progress")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"error: {path}: the camera sees too little of the arm" in proc.stderr


@pytest.mark.parametrize("below", [False, True])
def test_collect_script_names_an_out_that_is_a_file(tmp_path, below):
    """--out naming an existing file (or a path below one): one line naming --out, before
    anything is recorded; the file is untouched."""
    path = tmp_path / "data.h5"
    path.write_text("not a folder")
    out = path / "sim" if below else path
    proc = run_script("collect_data.py", "--out", out, "--frames", "10", "--no-progress")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"collect_data.py: error: --out {out}{f': {path}' if below else ''} is a file, not a "
        "directory: pass the directory for the shards (one that does not exist is made)."]
    assert path.read_text() == "not a folder"


def test_verify_flags_shards_whose_frames_hold_no_arm(tmp_path):
    config = StationConfig()
    config.camera.width = config.camera.height = 32
    write_shard(tmp_path, 0, config)
    empty = write_shard(tmp_path, 1, config, arm=False)
    bad = verify(tmp_path)
    assert list(bad) == [empty]
    assert "trajectory_0000: 6 of 6 frames hold no arm pixel" in bad[empty]
    proc = run_script("collect_data.py", "--out", tmp_path, "--verify")
    assert proc.returncode == 1 and f"BAD {empty}: trajectory_0000: 6 of 6" in proc.stdout


def _config_32(changes=None):
    """A 32x32 station config with ``changes`` ({"section.key": value})."""
    config = StationConfig()
    config.camera.width = config.camera.height = 32
    for dotted, value in (changes or {}).items():
        section, key = dotted.split(".")
        setattr(getattr(config, section), key, value)
    return config


@pytest.mark.parametrize("change,says", [
    ({"noise.enabled": True}, "noise.enabled False vs True"),
    ({"arm.kp": [900.0] * 7}, r"arm.kp \[800.0"),
    ({"room.back_wall_y": 1.5}, "room.back_wall_y 0.9 vs 1.5"),
    ({"camera.depth_range": [0.1, 3.0]}, r"camera.depth_range \[0.1, 6.0\] vs \[0.1, 3.0\]"),
])
def test_shards_whose_data_means_something_else_are_refused(tmp_path, change, says):
    clean = _config_32()
    write_shard(tmp_path, 0, clean)
    write_shard(tmp_path, 1, clean)
    odd = write_shard(tmp_path, 2, _config_32(change))
    with pytest.raises(ShardError, match=rf"{tmp_path / shard_name(0)} and {odd} were recorded "
                       rf"with different settings: {says}"):
        FramePairDataset(tmp_path, split=None)
    assert "different settings" in verify(tmp_path)[tmp_path]


def test_shards_that_differ_only_in_bookkeeping_mix(tmp_path):
    """Seeds, the sampling and motion distributions, and a clean sensor's unused noise
    parameters do not change what the data means."""
    write_shard(tmp_path, 0, _config_32())
    write_shard(tmp_path, 1, _config_32({"recording.seed": 7, "motions.ramp_time": 0.5,
                                         "sampling.center": [0.7, -0.3, 0, 1.3, 0, 0.5, 0],
                                         "noise.depth_sigma_base": 0.01,
                                         "arm.initial_positions": [0.0] * 7}))
    assert verify(tmp_path) == {}
    assert FramePairDataset(tmp_path, split=None).metadata["seeds"] == [0, 7]


def test_a_second_collection_into_the_same_folder_is_refused(sim_config, tmp_path):
    """The issue's fault: the same command twice at once. The second is refused while the
    first holds its shards' locks, and deletes nothing of the first's; after kill -9 of the
    first, its locks are gone with it."""
    cfg = tmp_path / "c.yaml"
    config = small_config(sim_config)
    cfg.write_text(dump_yaml(config))
    out = tmp_path / "data"
    first = subprocess.Popen([sys.executable, str(COLLECT), "--config", str(cfg), "--out",
                              str(out), "--frames", "2000", "--no-progress"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while not list(out.glob("shard-*.h5")) and time.time() < deadline:
            assert first.poll() is None, "the first collection ended early"
            time.sleep(0.05)
        with pytest.raises(ShardError, match=f"Another collection is recording into {out} "
                           "now: it holds the locks"):
            collect(config, out, 2000, show_progress=False)
        assert first.poll() is None  # still recording: nothing of it was deleted
    finally:
        first.kill()  # SIGKILL
        first.wait()
    ShardLocks(out, range(400)).close()  # every lock went with the killed process
    assert verify(out) == {}


@pytest.fixture(scope="module")
def synthetic_shards(tmp_path_factory):
    """Six 32x32 shards of four trajectories: every split holds pairs."""
    root = tmp_path_factory.mktemp("shards")
    config = StationConfig()
    config.camera.width = config.camera.height = 32
    for i in range(6):
        write_shard(root, i, config, trajectories=4)
    return root


def test_checkpoints_of_recorded_data_hold_only_plain_types(synthetic_shards, tmp_path):
    config = _tiny_train_config(iterations=2, val_every=2)
    train(config, FramePairDataset(synthetic_shards, "train"),
          FramePairDataset(synthetic_shards, "val"), tmp_path, progress=False)
    for name in ("last.pt", "best.pt"):
        checkpoint = torch.load(tmp_path / name, weights_only=True)
        assert len(checkpoint["data"]["camera_pose"]) == 4  # an array, stored as lists


def test_train_script_names_a_bad_last_checkpoint_without_a_traceback(synthetic_shards,
                                                                       tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text("model:\n  height: 32\n  width: 32\nbatch_size: 2\nthreads: 1\n")
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(os.urandom(4096))
    proc = run_script("train.py", "--model", "sepn", "--data", synthetic_shards, "--out", run,
                   "--config", config)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert f"train.py: error: checkpoint {run / 'last.pt'} is not a whole" in proc.stderr


def test_evaluate_script_names_a_bad_checkpoint_without_a_traceback(synthetic_shards,
                                                                     tmp_path):
    path = _bad_checkpoint(tmp_path, "truncated")
    proc = run_script("evaluate.py", "--checkpoints", path, "--data", synthetic_shards, "--out",
                   tmp_path / "eval")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert f"evaluate.py: error: checkpoint {path} is not a whole" in proc.stderr


def test_a_full_disk_ends_an_evaluation_in_one_line(synthetic_shards, small_disk, tmp_path):
    """On a disk that fills for real (a tmpfs): the evaluation measures, then ends in one
    line naming the file it could not write; nothing half-written is left, and the same
    command writes everything once space is freed."""
    train(_tiny_train_config(iterations=2, val_every=2), FramePairDataset(synthetic_shards,
          "train"), FramePairDataset(synthetic_shards, "val"), tmp_path / "run",
          progress=False)
    out = small_disk.path / "eval"
    args = ["--checkpoints", tmp_path / "run" / "last.pt", "--noisy-data", synthetic_shards,
            "--resolution-tasks", "", "--pairs", "4", "--out", out]
    small_disk.fill()
    full = run_script("evaluate.py", *args)
    assert error_line(full) == (
        f"evaluate.py: error: Writing {out / 'evaluation.json'} failed ([Errno 28] No space "
        "left on device): nothing partial is left and evaluation.json was not written; the "
        "files written before it are whole. The disk is full: free space and rerun the same "
        "command to measure again (an evaluation starts over).")
    assert list(out.iterdir()) == []
    small_disk.free()
    again = run_script("evaluate.py", *args)
    assert again.returncode == 0, again.stderr
    assert "| sepn | noisy |" in (out / "prediction_table.md").read_text()


def test_servo_sweep_names_a_bad_checkpoint_without_a_traceback(tmp_path):
    path = _bad_checkpoint(tmp_path, "code")
    proc = run_script("servo_sweep.py", "--models", path, "--methods", "gn", "--task-names",
                   "task0", "--out", tmp_path / "sweep")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert f"servo_sweep.py: error: checkpoint {path} holds code (io.open)" in proc.stderr
    assert not (tmp_path / "ran").exists()


def test_servo_sweep_names_an_unknown_method_in_one_line(tmp_path):
    proc = run_script("servo_sweep.py", "--methods", "gn,foo", "--task-names", "task0", "--out",
                   tmp_path / "sweep")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "servo_sweep.py: error: argument --methods: 'foo' is not a method (choose from gn, "
        "backprop, mpc, comma-separated)")
    assert not (tmp_path / "sweep").exists()  # refused before anything runs
