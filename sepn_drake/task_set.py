"""The task-set files (``diagrams/tasks*.yaml``): each task's start and goal joint
configurations and keep-out boxes, loaded and checked by ``load_tasks``.

The file format alone, below every stage: training and evaluation read the goals of a
development set from it; ``experiments.tasks`` checks tasks against a station and makes new
sets.
"""

import dataclasses
from pathlib import Path

from .config import DIAGRAMS_DIR, NUM_JOINTS, load_yaml


@dataclasses.dataclass
class ServoTask:
    name: str = ""
    start: list[float] = dataclasses.field(default_factory=list)
    goal: list[float] = dataclasses.field(default_factory=list)
    # Keep-out boxes in the camera frame, [x_min, y_min, z_min, x_max, y_max, z_max] (m),
    # that no link origin may enter on the way (ServoConfig.keepout_boxes).
    keepout: list[list[float]] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class TaskSet:
    # How the tasks were made (for the record; loading does not regenerate them).
    seed: int = 0
    mean_error_deg: float = 0.0
    tasks: list[ServoTask] = dataclasses.field(default_factory=list)


class TaskError(ValueError):
    """A task cannot be run (outside the joint limits, out of view); names task and joint."""


def load_tasks(path: str | Path = DIAGRAMS_DIR / "tasks.yaml") -> list[ServoTask]:
    task_set = load_yaml(path, TaskSet)
    if not task_set.tasks:
        raise TaskError(f"{path} holds no tasks.")
    for i, task in enumerate(task_set.tasks):
        task.name = task.name or f"task{i}"
        for key in ("start", "goal"):
            if len(getattr(task, key)) != NUM_JOINTS:
                raise TaskError(f"{path}: {task.name}.{key} must have {NUM_JOINTS} joint "
                                "positions.")
        for j, box in enumerate(task.keepout):
            if len(box) != 6 or not all(lo < hi for lo, hi in zip(box[:3], box[3:])):
                raise TaskError(f"{path}: {task.name}.keepout[{j}] = {box} must be [x_min, "
                                "y_min, z_min, x_max, y_max, z_max] (m, camera frame), each "
                                "min below its max.")
    return task_set.tasks
