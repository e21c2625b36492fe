"""Do the finisher's moves keep out of keep-out boxes? Gauss-Newton with and without the
finisher on the first tasks of the keep-out development set, the shipped depth-only model,
fp32: each run's keep-out violations (steps with a true link origin inside a box) and its
closest approach (m, positive outside).

    python studies/own_moves/keepout_check.py [--tasks diagrams/tasks_keepout_dev_seed8.yaml] [-n 6]
"""

import argparse

from sepn_drake.config import DIAGRAMS_DIR, MODELS_DIR, load_station_config
from sepn_drake.experiments.closed_loop import run_task
from sepn_drake.task_set import load_tasks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=str(DIAGRAMS_DIR / "tasks_keepout_dev_seed8.yaml"))
    parser.add_argument("-n", type=int, default=6)
    args = parser.parse_args()
    config = load_station_config(DIAGRAMS_DIR / "sim.yaml")
    model = str(MODELS_DIR / "checkpoints" / "wrist" / "sepn_relative100.pt")
    print("| task | servo | success | reached the goal | violations | closest approach (m) |")
    print("|---|---|---|---|---|---|")
    for task in load_tasks(args.tasks)[:args.n]:
        for on in (True, False):
            r = run_task(config, model, "gn", task, {"runtime.precision": "fp32",
                                                     "own_moves.enabled": on})
            print(f"| {task.name} | {'with the finisher' if on else 'pose step alone'} | "
                  f"{r['success']} | {r['reached_goal']} | {r['keepout_violations']} | "
                  f"{r.get('keepout_min_depth_m', float('nan')):.4f} |", flush=True)


if __name__ == "__main__":
    main()
