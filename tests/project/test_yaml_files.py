"""Every YAML file of the repository loads with its own loader, so that a broken file (a
misspelt key, a base: that is gone, a task outside the format) fails here, not in a run."""

from pathlib import Path

import pytest

from sepn_drake.config import REPO_ROOT, StationConfig, load_station_config
from sepn_drake.experiments.push_tasks import load_push_tasks
from sepn_drake.learning.goal_relative import EstimatorConfig, load_estimator_settings
from sepn_drake.learning.train_config import TrainConfig, load_train_config
from sepn_drake.task_set import load_tasks

# Folders of the working tree that hold outputs, not files of the repository (.gitignore).
OUTPUT_DIRS = {"outputs", "data", "runs", "build", "logs"}


def _yaml_files() -> list[Path]:
    files = []
    for path in sorted(REPO_ROOT.rglob("*.y*ml")):
        parts = path.relative_to(REPO_ROOT).parts
        if any(p.startswith(".") for p in parts) or parts[0] in OUTPUT_DIRS:
            continue
        files.append(path)
    return files


def kind_of(path: Path) -> str | None:
    """What a YAML file is, by where it lives: "train" (configs/, a study's configs/, a
    checkpoint's *.train_config.yaml), "estimator" (*.estimator_config.yaml),
    "push_tasks" (push_tasks*.yaml), "tasks" (tasks*.yaml, a study's tasks/) or
    "station" (diagrams/, a study's diagrams/); None when no rule says."""
    rel = path.relative_to(REPO_ROOT)
    folder = rel.parent.name
    if path.name.endswith(".estimator_config.yaml"):
        return "estimator"
    if path.name.endswith(".train_config.yaml") or folder == "configs":
        return "train"
    if path.name.startswith("push_tasks"):
        return "push_tasks"
    if path.name.startswith("tasks") or folder == "tasks":
        return "tasks"
    if folder == "diagrams":
        return "station"
    return None


FILES = _yaml_files()


def test_the_search_finds_every_kind():
    kinds = [kind_of(p) for p in FILES]
    assert len(FILES) >= 60 and {"train", "tasks", "station"} <= set(kinds)


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(REPO_ROOT)))
def test_every_yaml_file_loads_with_its_loader(path):
    kind = kind_of(path)
    assert kind is not None, (f"{path.relative_to(REPO_ROOT)}: no rule in {__file__} says "
                              "which loader reads it; add one to kind_of")
    if kind == "train":
        assert isinstance(load_train_config(path), TrainConfig)
    elif kind == "estimator":
        assert isinstance(load_estimator_settings(path)[0], EstimatorConfig)
    elif kind == "station":
        assert isinstance(load_station_config(path), StationConfig)
    elif kind == "push_tasks":
        tasks = load_push_tasks(path)
        assert tasks and all(len(t.arm_start) == len(t.arm_goal) == 7 for t in tasks)
    else:
        tasks = load_tasks(path)
        assert tasks and all(len(t.start) == len(t.goal) == 7 for t in tasks)
