#!/usr/bin/env python
"""One convergence figure (the paper's Fig. 5 analog) from one or more servo sweeps.

    python studies/table1/convergence_figure.py outputs/sweep_a outputs/sweep_b \\
        --out docs/figures/fig5_sensor.png

Each sweep folder is what ``scripts/servo_sweep.py`` wrote (summary.csv and runs/). Every
curve is the mean absolute error of the top six joints (s0..w1, the joints every model
controls) over a model's tasks, per control iteration; a run that stopped early holds its
last value.
"""

import argparse
import sys
from pathlib import Path

from sepn_drake.experiments.sweep import load_results, plot_convergence

TOP_SIX = list(range(6))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweeps", nargs="+", type=Path)
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args(argv)
    try:
        results = [r for folder in args.sweeps for r in load_results(folder)]
    except FileNotFoundError as e:
        sys.exit(f"convergence_figure.py: error: {e}")
    for r in results:
        r["controlled_joints"] = TOP_SIX
    plot_convergence(results, args.out)
    print(f"wrote {args.out} ({len(results)} runs)")


if __name__ == "__main__":
    main()
