"""Bad inputs and faults (issue 12, docs/reliability.md): each is refused with an error that
names the file, the key or task, and the fix; nothing is lost, nothing runs from a file."""

import subprocess
import sys

import pytest

from sepn_drake.config import REPO_ROOT, ConfigError, StationConfig, load_yaml
from sepn_drake.tasks import ServoTask, TaskError, check_task, load_tasks
from sepn_drake.training import TrainConfig, load_train_config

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
    """A training config holds only what it changes from train_cpu.yaml: the error names the
    override file, not the base."""
    path = tmp_path / "mine.yaml"
    path.write_text("learning_rate: .nan\n")
    with pytest.raises(ConfigError, match=f"{path}: learning_rate is"):
        load_train_config(path)
    path.write_text("model:\n  height: sixty\n")
    with pytest.raises(ConfigError, match=f"{path}: model.height must be an integer"):
        load_train_config(path)
    path.write_text("batch_size: 8\n")
    assert load_train_config(path).batch_size == 8
    assert isinstance(load_yaml(REPO_ROOT / "configs" / "train_cpu.yaml", TrainConfig),
                      TrainConfig)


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
    proc = subprocess.run([sys.executable, str(REPO_ROOT / "scripts" / "build_and_sim.py"),
                           "--model", "oracle", "--tasks", str(path), "--task", "1",
                           "--out", str(tmp_path / "out"), "--no-replay"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert f"build_and_sim.py: error: Config file {path}: tasks[1] (broken)" in proc.stderr
