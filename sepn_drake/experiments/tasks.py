"""Servoing tasks against a station: ``check_task``, and the generators of new task sets
(the file format and ``load_tasks``: ``sepn_drake.task_set``)."""

import argparse
from pathlib import Path

import numpy as np

from ..config import DIAGRAMS_DIR, RIGHT_ARM_JOINTS, ConfigError, dump_yaml, load_station_config
from ..sim import object_scene
from ..sim.baxter_model import PART_NAMES
from ..sim.station import (
    MIN_LINK_PIXELS,
    arm_instance,
    joint_limits,
    link_pixel_counts,
    make_station,
    set_arm_positions,
    station_plant,
    well_in_view,
)
from ..task_set import ServoTask, TaskError, TaskSet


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


def _sampling_box(station, sampling_config) -> tuple:
    """The data distribution's box within the joint limits: (lo, hi, centre)."""
    lower, upper = joint_limits(station)
    center = np.asarray(sampling_config.center)
    half = np.asarray(sampling_config.half_range)
    return np.maximum(center - half, lower), np.minimum(center + half, upper), center


def _clear_of_the_scene(station, context, ends, samples: int = 10) -> bool:
    """In an object scene: the arm touches neither the table nor the box (at its default
    pose) anywhere on the straight joint-space line between the task's ends; always True
    in the arm-only scene."""
    plant = station_plant(station)
    if not object_scene.has_object(plant):
        return True
    query = station.GetOutputPort("query_object")
    for f in np.linspace(0.0, 1.0, samples):
        set_arm_positions(station, context, (1 - f) * ends[0] + f * ends[1])
        if object_scene.arm_contacts(plant, query.Eval(context), arm_instance(plant)):
            return False
    return True


def _task_set(station, n: int, seed: int, draw) -> TaskSet:
    """n tasks from ``draw()`` -> (start, goal) or None, kept where every link is well in
    view at both ends (and, in an object scene, the arm clear of the table and the box
    between them)."""
    context = station.CreateDefaultContext()
    tasks = []
    while len(tasks) < n:
        ends = draw()
        if ends is not None and all(well_in_view(station, context, q) for q in ends) \
                and _clear_of_the_scene(station, context, ends):
            tasks.append(ServoTask(name=f"task{len(tasks)}",
                                   start=np.round(ends[0], 4).tolist(),
                                   goal=np.round(ends[1], 4).tolist()))
    errors = [np.degrees(np.abs(np.subtract(t.goal, t.start))).mean() for t in tasks]
    return TaskSet(seed=seed, mean_error_deg=round(float(np.mean(errors)), 2), tasks=tasks)


def generate_tasks(station, sampling_config, n: int = 11, seed: int = 2018,
                   min_deg: float = 20.0, max_deg: float = 40.0) -> TaskSet:
    """Tasks whose goals differ from their starts by 20-40 degrees on every joint, both ends
    inside the data distribution's box and every link in view."""

    rng = np.random.default_rng(seed)
    lo, hi, _ = _sampling_box(station, sampling_config)

    def draw():
        offset = np.radians(rng.uniform(min_deg, max_deg, 7))
        start = np.empty(7)
        goal = np.empty(7)
        for j in range(7):
            width = hi[j] - lo[j]
            d = min(offset[j], 0.9 * width)
            s = lo[j] + rng.random() * (width - d)
            start[j], goal[j] = (s, s + d) if rng.random() < 0.5 else (s + d, s)
        return start, goal

    return _task_set(station, n, seed, draw)


def generate_far_tasks(station, sampling_config, n: int = 11, seed: int = 21,
                       min_frac: float = 0.35, max_frac: float = 0.9) -> TaskSet:
    """Far tasks: on every joint start and goal on opposite sides of the data box's centre,
    each min_frac-max_frac of the way from the centre to the box's edge (about 43 degrees
    per joint on average against the 11's 30)."""
    rng = np.random.default_rng(seed)
    lo, hi, center = _sampling_box(station, sampling_config)

    def draw():
        side = rng.choice([-1.0, 1.0], 7)
        a, b = rng.uniform(min_frac, max_frac, (2, 7))
        reach = np.where(side > 0, hi - center, center - lo)  # towards the start's side
        back = np.where(side > 0, center - lo, hi - center)
        return center + side * a * reach, center - side * b * back

    return _task_set(station, n, seed, draw)


def gauss_newton_path(station, task: ServoTask, rate_hz: float = 30.0) -> np.ndarray:
    """(T, 7, 3): the links' origins in the camera frame along the oracle Gauss-Newton
    servo's path from ``task.start`` to ``task.goal`` (all seven joints, the default
    ServoConfig), each step's velocity integrated over one period within the joint
    limits, as the station's integrator does."""
    from ..control.servo_config import ServoConfig  # torch: see sweep.py
    from ..control.servo_logic import ServoLogic, ServoState
    from ..control.servo_models import KinematicTransition

    config = ServoConfig(method="gn", controlled_joints=list(range(7)), rate_hz=rate_hz)
    logic = ServoLogic(config)
    transition = KinematicTransition(station_plant(station), 1.0 / rate_hz)
    lower, upper = joint_limits(station)
    context = station.CreateDefaultContext()
    port = station.GetOutputPort("baxter.link_poses_in_camera")

    def poses(q):
        set_arm_positions(station, context, q)
        return np.array(port.Eval(context)[:, :3, :])

    goal = poses(task.goal)
    q, state = np.asarray(task.start, float), ServoState()
    path = []
    while not state.done:
        P = poses(q)
        path.append(P[:, :, 3])
        state = logic.step(state, transition.residuals(P, goal, logic.joints))
        q = np.clip(q + state.command / rate_hz, lower, upper)
    return np.asarray(path)


def generate_keepout_tasks(station, sampling_config, n: int = 11, seed: int = 21,
                           half_size: float = 0.04, clearance: float = 0.06) -> TaskSet:
    """Keep-out tasks: tasks of ``generate_tasks``'s kind, each with a cube (half side
    ``half_size``, m, camera frame) centred where the oracle Gauss-Newton servo's path of
    the link that travels furthest (of e1..w2) is half way: start and goal lie on
    opposite sides of a region Gauss-Newton crosses. A task whose start or goal has a link
    origin within ``clearance`` of its cube is replaced by the next."""
    from ..control.mpc import box_depth

    candidates = _keepout_candidates(station, sampling_config, seed)
    tasks = []
    while len(tasks) < n:
        task = next(candidates)
        path = gauss_newton_path(station, task)
        steps = np.linalg.norm(np.diff(path, axis=0), axis=-1)  # (T - 1, 7)
        link = 3 + int(np.argmax(steps[:, 3:].sum(0)))
        arc = np.concatenate([[0.0], np.cumsum(steps[:, link])])
        centre = path[int(np.searchsorted(arc, arc[-1] / 2)), link]
        box = np.concatenate([centre - half_size, centre + half_size])
        ends = path[[0, -1]].reshape(-1, 3)
        if (box_depth(ends, box[None], clearance) > 0).any():
            continue
        tasks.append(ServoTask(name=f"task{len(tasks)}", start=task.start, goal=task.goal,
                               keepout=[box.round(4).tolist()]))
    errors = [np.degrees(np.abs(np.subtract(t.goal, t.start))).mean() for t in tasks]
    return TaskSet(seed=seed, mean_error_deg=round(float(np.mean(errors)), 2), tasks=tasks)


def _keepout_candidates(station, sampling_config, seed: int):
    """generate_tasks's tasks for ``seed``, one at a time, without end."""
    batch = 0
    while True:
        yield from generate_tasks(station, sampling_config, 11, seed * 1000 + batch).tasks
        batch += 1


FAMILIES = {
    "standard": (generate_tasks, "every joint differs by\n# 20-40 degrees, both ends inside "
                 "the data distribution and in view."),
    "far": (generate_far_tasks, "far tasks: on every joint\n# start and goal on opposite "
            "sides of the data box's centre, 35-90% of the way to its edge, in view."),
    "keepout": (generate_keepout_tasks, "keep-out tasks: standard\n# tasks, each with a cube "
                "(8 cm, camera frame) on the oracle Gauss-Newton path\n# of its furthest-"
                "travelling link, half way: no link origin may enter it."),
}


def main(argv=None) -> None:
    """Writes diagrams/tasks.yaml (deterministic for a seed), or a far or keep-out family."""

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"))
    parser.add_argument("--out", default=str(DIAGRAMS_DIR / "tasks.yaml"))
    parser.add_argument("--family", choices=sorted(FAMILIES), default="standard")
    parser.add_argument("--seed", type=int, default=2018)
    parser.add_argument("-n", type=int, default=11)
    args = parser.parse_args(argv)
    try:
        config = load_station_config(args.config)
    except ConfigError as e:
        parser.error(str(e))
    generate, what = FAMILIES[args.family]
    task_set = generate(make_station(config), config.sampling, args.n, args.seed)
    header = ("# The servoing tasks: start and goal right-arm joint positions (rad, s0..w2).\n"
              f"# Made by `python -m sepn_drake.experiments.tasks --family {args.family}` (seed "
              f"below); {what}\n")
    Path(args.out).write_text(header + dump_yaml(task_set))
    print(f"wrote {args.out}: {len(task_set.tasks)} tasks, mean initial error "
          f"{task_set.mean_error_deg} deg per joint")


if __name__ == "__main__":
    main()
