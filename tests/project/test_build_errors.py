"""Config errors found while building are one line naming the file, like a bad key's."""

import pytest

from sepn_drake.config import ConfigError, load_station_config
from sepn_drake.experiments import demo
from sepn_drake.task_set import TaskError, load_tasks


def test_a_sensor_that_is_no_multiple_of_the_model_is_named_with_its_file(tmp_path):
    path = tmp_path / "odd_sensor.yaml"
    path.write_text("camera:\n  sensor_width: 300\n  sensor_height: 240\n")
    with pytest.raises(ConfigError, match=r"odd_sensor\.yaml.*camera\.sensor_width"):
        load_station_config(path)


def test_the_main_job_says_it_in_one_line(tmp_path, capsys):
    path = tmp_path / "odd_sensor.yaml"
    path.write_text("camera:\n  sensor_width: 320\n  sensor_height: 200\n")
    with pytest.raises(SystemExit) as exit_info:
        demo.main(["--config", str(path), "--out", str(tmp_path / "out"), "--no-replay"])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "odd_sensor.yaml" in err[0] and "integer multiple" in err[0]


def test_a_keepout_box_with_min_above_max_is_named_with_its_task(tmp_path):
    path = tmp_path / "tasks.yaml"
    path.write_text("tasks:\n- name: boxed\n  start: [0, 0, 0, 1, 0, 0.5, 0]\n"
                    "  goal: [0.1, 0, 0, 1, 0, 0.5, 0]\n"
                    "  keepout: [[0.1, 0, 0.5, 0.0, 0.1, 0.6]]\n")
    with pytest.raises(TaskError, match=r"tasks\.yaml: boxed\.keepout\[0\].*min below its max"):
        load_tasks(path)
