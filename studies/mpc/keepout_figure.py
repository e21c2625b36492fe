#!/usr/bin/env python
"""Gauss-Newton's and PoseMPC's link paths on a keep-out task, the box drawn in.

    python studies/mpc/keepout_figure.py [--tasks studies/mpc/tasks/tasks_keepout_seed21.yaml] \
        [--task task0] [--model oracle] [--out studies/mpc/figures/keepout_paths.png]

Both servos run in the closed loop (``closed_loop.run_task``); the paths are the links'
TRUE origins in the camera frame at every controller step (the run's record), shown from
the camera (x right, y down) and from above (x, depth z).
"""

import argparse
from pathlib import Path

import numpy as np

from sepn_drake.config import DIAGRAMS_DIR, load_station_config
from sepn_drake.experiments.closed_loop import run_task
from sepn_drake.sim.baxter_model import PART_NAMES
from sepn_drake.task_set import load_tasks

STUDY = Path(__file__).resolve().parent  # the study's task sets and figures


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=str(STUDY / "tasks" / "tasks_keepout_seed21.yaml"))
    parser.add_argument("--task", default="task0")
    parser.add_argument("--model", default="oracle")
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"))
    parser.add_argument("--out", default=str(STUDY / "figures" / "keepout_paths.png"))
    args = parser.parse_args(argv)
    task = next((t for t in load_tasks(args.tasks) if t.name == args.task), None)
    if task is None or not task.keepout:
        parser.error(f"--task {args.task} is not a keep-out task of {args.tasks}")
    config = load_station_config(args.config)
    runs = {method: run_task(config, args.model, method, task) for method in ("gn", "mpc")}

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    views = ((0, 1, "x (m, camera right)", "y (m, camera down)", "seen from the camera"),
             (0, 2, "x (m, camera right)", "z (m, depth)", "seen from above"))
    styles = {"gn": ("tab:red", "Gauss-Newton"), "mpc": ("tab:blue", "PoseMPC")}
    for ax, (i, j, xlabel, ylabel, title) in zip(axes, views, strict=True):
        for box in task.keepout:
            lo, hi = np.asarray(box[:3]), np.asarray(box[3:])
            ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j],
                                   color="k", alpha=0.25, label="keep-out box"))
        for method, run in runs.items():
            color, name = styles[method]
            origins = np.asarray(run["link_origins"])  # (T, 7, 3)
            label = (f"{name}: {run['iterations']} steps, "
                     f"{run['keepout_violations']} steps inside, "
                     f"{'success' if run['success'] else 'failed'}")
            for k in range(origins.shape[1]):
                ax.plot(origins[:, k, i], origins[:, k, j], color=color, lw=1.2,
                        label=label if k == 0 else None)
                ax.plot(*origins[0, k, [i, j]], "o", color="k", ms=3)
                ax.plot(*origins[-1, k, [i, j]], "x", color=color, ms=6)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="datalim")
        if j == 1:
            ax.invert_yaxis()  # image rows grow downwards
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    fig.legend(unique.values(), unique.keys(), loc="lower center", ncol=3, fontsize=8)
    fig.suptitle(f"{args.model}: the true origins of links {', '.join(PART_NAMES)} "
                 f"({Path(args.tasks).name} {task.name}; o start, x end)", fontsize=9)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    for method, run in runs.items():
        print(f"{method}: success {run['success']}, {run['iterations']} iterations, "
              f"{run['keepout_violations']} steps inside the box, closest approach "
              f"{run['keepout_min_depth_m']:.3f} m outside (negative: inside)")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
