#!/usr/bin/env python
"""One convergence figure (the paper's Fig. 5 analog) from one or more servo sweeps.

    python scripts/convergence_figure.py outputs/sweep_a outputs/sweep_b --out docs/fig5.png

Each sweep folder is what ``scripts/servo_sweep.py`` wrote (summary.csv and runs/). Every
curve is the mean absolute error of the top six joints (s0..w1, the joints every model
controls) over a model's tasks, per control iteration; a run that stopped early holds its
last value.
"""

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from sepn_drake.control.sweep import plot_convergence

TOP_SIX = list(range(6))


def load_sweep(folder: Path) -> list[dict]:
    summary = folder / "summary.csv"
    if not summary.exists():
        sys.exit(f"convergence_figure.py: error: {summary} not found: pass folders written "
                 "by scripts/servo_sweep.py")
    results = []
    with open(summary, newline="") as f:
        for row in csv.DictReader(f):
            run = folder / "runs" / f"{row['model']}__{row['method']}__{row['task']}.csv"
            with open(run, newline="") as g:
                errors = [[float(r[f"err_deg_j{j}"]) for j in range(7)]
                          for r in csv.DictReader(g)]
            results.append({"model": row["model"], "method": row["method"],
                            "task": row["task"], "success": row["success"] == "True",
                            "joint_errors_deg": np.asarray(errors),
                            "controlled_joints": TOP_SIX})
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweeps", nargs="+", type=Path)
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args()
    results = [r for folder in args.sweeps for r in load_sweep(folder)]
    plot_convergence(results, args.out)
    print(f"wrote {args.out} ({len(results)} runs)")


if __name__ == "__main__":
    main()
