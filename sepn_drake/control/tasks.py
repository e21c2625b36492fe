"""Servoing tasks: start and goal joint configurations, loaded from ``diagrams/tasks.yaml``."""

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from ..config import DIAGRAMS_DIR, dump_yaml, load_station_config, load_yaml
from ..sim.baxter_model import PART_NAMES
from ..sim.station import (
    MIN_LINK_PIXELS,
    RIGHT_ARM_JOINTS,
    joint_limits,
    link_pixel_counts,
    make_station,
)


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
            if len(getattr(task, key)) != 7:
                raise TaskError(f"{path}: {task.name}.{key} must have 7 joint positions.")
    return task_set.tasks


def check_task(station, task: ServoTask) -> None:
    """Both ends finite, inside the joint limits and with every link in view, or a
    TaskError."""

    lower, upper = joint_limits(station)
    context = station.CreateDefaultContext()
    for key in ("start", "goal"):
        q = np.asarray(getattr(task, key), float)
        # NaN passes the limit test below and stops Drake with a message naming no task.
        bad = np.flatnonzero(~np.isfinite(q))
        if len(bad):
            j = bad[0]
            raise TaskError(f"{task.name}: {key} {RIGHT_ARM_JOINTS[j]} is {q[j]}; every joint "
                            "position must be a finite number of radians.")
        outside = np.flatnonzero((q < lower) | (q > upper))
        if len(outside):
            j = outside[0]
            raise TaskError(f"{task.name}: {key} {RIGHT_ARM_JOINTS[j]} = {q[j]:.3f} rad is "
                            f"outside its limits [{lower[j]:.3f}, {upper[j]:.3f}].")
        counts = link_pixel_counts(station, context, q)
        hidden = [PART_NAMES[i] for i in np.flatnonzero(counts < MIN_LINK_PIXELS)]
        if hidden:
            raise TaskError(f"{task.name}: at the {key} configuration the camera does not see "
                            f"link(s) {hidden} (fewer than {MIN_LINK_PIXELS} pixels); choose a "
                            "configuration in view.")


def generate_tasks(station, sampling_config, n: int = 11, seed: int = 2018,
                   min_deg: float = 20.0, max_deg: float = 40.0) -> TaskSet:
    """Tasks whose goals differ from their starts by 20-40 degrees on every joint, both ends
    inside the data distribution's box and every link in view."""

    rng = np.random.default_rng(seed)
    lower, upper = joint_limits(station)
    center = np.asarray(sampling_config.center)
    half = np.asarray(sampling_config.half_range)
    lo, hi = np.maximum(center - half, lower), np.minimum(center + half, upper)
    context = station.CreateDefaultContext()
    tasks = []
    while len(tasks) < n:
        offset = np.radians(rng.uniform(min_deg, max_deg, 7))
        start = np.empty(7)
        goal = np.empty(7)
        for j in range(7):
            width = hi[j] - lo[j]
            d = min(offset[j], 0.9 * width)
            s = lo[j] + rng.random() * (width - d)
            start[j], goal[j] = (s, s + d) if rng.random() < 0.5 else (s + d, s)
        ok = all((link_pixel_counts(station, context, q) >= 3 * MIN_LINK_PIXELS).all()
                 for q in (start, goal))
        if ok:
            tasks.append(ServoTask(name=f"task{len(tasks)}", start=start.round(4).tolist(),
                                   goal=goal.round(4).tolist()))
    errors = [np.degrees(np.abs(np.subtract(t.goal, t.start))).mean() for t in tasks]
    return TaskSet(seed=seed, mean_error_deg=round(float(np.mean(errors)), 2), tasks=tasks)


def main() -> None:
    """Writes diagrams/tasks.yaml (deterministic for a seed)."""


    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"))
    parser.add_argument("--out", default=str(DIAGRAMS_DIR / "tasks.yaml"))
    parser.add_argument("--seed", type=int, default=2018)
    parser.add_argument("-n", type=int, default=11)
    args = parser.parse_args()
    config = load_station_config(args.config)
    task_set = generate_tasks(make_station(config), config.sampling, args.n, args.seed)
    header = ("# The servoing tasks: start and goal right-arm joint positions (rad, s0..w2).\n"
              "# Made by `python -m sepn_drake.control.tasks` (seed below); "
              "every joint differs by\n"
              "# 20-40 degrees, both ends inside the data distribution and in view.\n")
    Path(args.out).write_text(header + dump_yaml(task_set))
    print(f"wrote {args.out}: {len(task_set.tasks)} tasks, mean initial error "
          f"{task_set.mean_error_deg} deg per joint")


if __name__ == "__main__":
    main()
