#!/usr/bin/env python
"""Issue 21's tables from servo sweep folders: PoseMPC against Gauss-Newton, per pose
source and task set, with each goal measured, met or missed; and the planners compared.

    python studies/mpc/mpc_report.py --root outputs/issue21 \
        [--json studies/mpc/results/benchmarks_mpc.json] [--update studies/mpc/README.md]

Reads the folders scripts/servo_sweep.py wrote (their runs/*.json): ``<source>_<set>``
for the goals (source: oracle, ja, do; set: 11, far, keepout) and ``dev_<set>_<planner>``
for the planner comparison. A folder that is missing or unfinished is reported as such.
``--update FILE`` rewrites the tables between FILE's ``<!-- mpc_report:goals -->`` /
``<!-- mpc_report:planners -->`` and ``<!-- /mpc_report -->`` markers.
"""

import argparse
import json
import re
from pathlib import Path

import numpy as np

from sepn_drake.experiments.sweep import mean_compute_ms, run_records
from sepn_drake.learning.precision import cpu_info

SOURCES = {"oracle": "oracle (true poses)", "ja": "SE3-Pose-Net +JA",
           "do": "SE3-Pose-Net depth-only"}
SETS = {"11": "the 11", "far": "far (seed 21)", "keepout": "keep-out (seed 21)"}
ITERATION_RATIO = 0.7  # MPC's iterations at most this x Gauss-Newton's
KEEPOUT_SUCCESSES = 9  # of 11, with no violation
CONTROL_HZ = 30.0


def _stats(records: list[dict]) -> dict:
    return {"runs": len(records), "success": sum(r["success"] for r in records),
            "reached_goal": sum(r.get("reached_goal", r["success"]) for r in records),
            "mean_iterations": float(np.mean([r["iterations"] for r in records])),
            "final_mean_error_deg": float(np.mean([r["final_mean_error_deg"] for r in records])),
            "violating_runs": sum(r.get("keepout_violations", 0) > 0 for r in records),
            "violation_steps": int(sum(r.get("keepout_violations", 0) for r in records)),
            "compute_ms_mean": mean_compute_ms(records),
            "compute_ms_max": float(max(r.get("compute_ms_max", np.nan) for r in records))}


def _by_method(folder: Path) -> dict:
    if not (folder / "runs").is_dir():
        return {}
    groups = {}
    for r in run_records(folder):
        groups.setdefault(r["method"], []).append(r)
    return {m: _stats(rs) for m, rs in groups.items()}


def goals(root: Path) -> tuple[list[str], dict]:
    lines = ["| pose source | tasks | Gauss-Newton: success, mean iterations, final joint "
             "error (deg), runs into the box | PoseMPC: the same | MPC / GN "
             "iterations | planning ms/step (mean, max) | goal | met? |",
             "|---|---|---|---|---|---|---|---|"]
    data = {}
    for source, source_name in SOURCES.items():
        for name, set_name in SETS.items():
            stats = _by_method(root / f"{source}_{name}")
            data[f"{source}_{name}"] = stats
            gn, mpc = stats.get("gn"), stats.get("mpc")
            if not gn or not mpc or gn["runs"] != mpc["runs"]:
                lines.append(f"| {source_name} | {set_name} | not measured | not measured "
                             "| | | | not measured |")
                continue
            ratio = mpc["mean_iterations"] / gn["mean_iterations"]
            if name == "keepout":
                goal = f">= {KEEPOUT_SUCCESSES}/11 with no violation"
                met = mpc["success"] >= KEEPOUT_SUCCESSES * mpc["runs"] / 11
            else:
                goal = f"success >= GN's, iterations <= {ITERATION_RATIO}x"
                met = mpc["success"] >= gn["success"] and ratio <= ITERATION_RATIO
            lines.append(
                f"| {source_name} | {set_name} | {gn['success']}/{gn['runs']}, "
                f"{gn['mean_iterations']:.1f}, {gn['final_mean_error_deg']:.1f}, "
                f"{gn['violating_runs']} | {mpc['success']}/{mpc['runs']}, "
                f"{mpc['mean_iterations']:.1f}, {mpc['final_mean_error_deg']:.1f}, "
                f"{mpc['violating_runs']} | {ratio:.2f} | {mpc['compute_ms_mean']:.1f}, "
                f"{mpc['compute_ms_max']:.0f} | {goal} | {'met' if met else 'missed'} |")
    return lines, data


def planners(root: Path) -> tuple[list[str], dict]:
    lines = ["| tasks (development, oracle) | planner | success | mean iterations | runs into "
             "the box | planning ms/step (mean) |", "|---|---|---|---|---|---|"]
    data = {}
    for name in ("far_dev", "keepout_dev"):
        for planner in ("mppi", "ilqr"):
            stats = _by_method(root / f"dev_{name}_{planner}").get("mpc")
            data[f"{name}_{planner}"] = stats
            if not stats:
                lines.append(f"| {name} | {planner} | not measured | | | |")
                continue
            lines.append(f"| {name} (seed 8) | {planner} | {stats['success']}/{stats['runs']} "
                         f"| {stats['mean_iterations']:.1f} | {stats['violating_runs']} | "
                         f"{stats['compute_ms_mean']:.1f} |")
    return lines, data


def update(path: Path, tables: dict) -> None:
    """Replaces each marked table of ``path`` by the measured one."""
    text = path.read_text()
    for name, lines in tables.items():
        pattern = re.compile(rf"(<!-- mpc_report:{name} -->\n).*?(<!-- /mpc_report -->)",
                             re.S)
        if not pattern.search(text):
            raise SystemExit(f"{path} has no <!-- mpc_report:{name} --> ... "
                             "<!-- /mpc_report --> markers")
        table = "\n".join(lines) + "\n"
        text = pattern.sub(lambda m, table=table: m.group(1) + table + m.group(2), text)
    path.write_text(text)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default="outputs/issue21")
    parser.add_argument("--json", default=None, help="also write the numbers here")
    parser.add_argument("--update", default=None, help="rewrite the marked tables here")
    args = parser.parse_args(argv)
    root = Path(args.root)
    goal_lines, goal_data = goals(root)
    planner_lines, planner_data = planners(root)
    print("\n".join(goal_lines))
    print()
    print("\n".join(planner_lines))
    print(f"\nCPU: {cpu_info()[0]}")
    if args.update:
        update(Path(args.update), {"goals": goal_lines, "planners": planner_lines})
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"cpu": cpu_info()[0], "goals": goal_data, "planners": planner_data}, indent=1))


if __name__ == "__main__":
    main()
