#!/usr/bin/env python
"""One markdown row per training run of the depth-only ablation
(studies/depth_only_ablation/README.md), from the outputs of scripts/evaluate.py and
scripts/servo_sweep.py.

    python studies/depth_only_ablation/ablation_table.py \\
        --row "shipped fc, 16k" outputs/eval_base models/checkpoints/sepn_cpu_60x80.pt \\
            outputs/sweep_base \\
        --row "keypoints + noise, 16k" outputs/eval_kp runs/sepn_kp/best.pt outputs/sweep_kp

Each --row takes a label, an evaluation directory (its evaluation.json), the checkpoint
(its iterations, wall time and CPU) and a sweep prefix: the sweeps
PREFIX_tasks_sim, PREFIX_tasks_noisy, PREFIX_tasks_seed2026_sim and
PREFIX_tasks_seed2026_noisy (Gauss-Newton) whose summary.csv rows of that checkpoint are
counted. A sweep that is missing shows as "-".
"""

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from sepn_drake.experiments.sweep import model_label
from sepn_drake.learning.checkpoints import load_checkpoint

SWEEPS = (("tasks", "sim"), ("tasks", "noisy"), ("tasks_seed2026", "sim"),
          ("tasks_seed2026", "noisy"))


def _sweep_cell(directory: Path, label: str) -> str:
    path = directory / "summary.csv"
    if not path.exists():
        return "-"
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["model"] == label and r["method"] == "gn"]
    if not rows:
        return "-"
    wins = sum(r["success"] == "True" for r in rows)
    error = np.mean([float(r["final_mean_error_deg"]) for r in rows])
    iterations = np.mean([float(r["iterations"]) for r in rows])
    return f"{wins}/{len(rows)} ({error:.2f} deg, {iterations:.0f} it)"


def _run_cell(checkpoint_path: Path) -> tuple[str, str]:
    checkpoint = load_checkpoint(checkpoint_path)
    iterations = checkpoint.get("train_config", {}).get("iterations")
    best = checkpoint.get("iteration")
    used = checkpoint.get("precision_used") or {}
    run_dir = Path((checkpoint.get("exported_from") or {}).get("path") or checkpoint_path).parent
    log = run_dir / "train_log.csv"  # seconds since the run (re)started
    wall = "not recorded"
    if log.exists():
        with open(log, newline="") as f:
            rows = list(csv.DictReader(f))
        if rows:
            wall = f"{float(rows[-1]['seconds']) / 60:.0f} min"
    cpu = used.get("cpu", "CPU not recorded")
    return f"{iterations} (best {best})", f"{wall}, {cpu}, {used.get('precision', '?')}"


def row(label: str, eval_dir: Path, checkpoint: Path, sweep_prefix: str) -> str:
    rows = json.loads((eval_dir / "evaluation.json").read_text())
    clean = next(r for r in rows if r["checkpoint"].endswith(checkpoint.name)
                 and r["test_set"] == "clean")
    noisy = next((r for r in rows if r["checkpoint"].endswith(checkpoint.name)
                  and r["test_set"] == "noisy"), None)
    iterations, run = _run_cell(checkpoint)
    rot = " ".join(f"{v:.1f}" for v in clean.get("link_rotation_error_deg", []))
    trans = " ".join(f"{v:.1f}" for v in clean.get("link_translation_error_cm", []))
    sens = " ".join(f"{v:.2f}" for v in clean.get("sensitivity", []))
    flow = f"{clean['zero_flow_ratio']:.1f}x / " + (
        f"{noisy['zero_flow_ratio']:.1f}x" if noisy else "-")
    label_in_sweeps = model_label(str(checkpoint))
    sweeps = [_sweep_cell(Path(f"{sweep_prefix}_{tasks}_{cond}"), label_in_sweeps)
              for tasks, cond in SWEEPS]
    return (f"| {label} | {iterations} | {run} | {rot} | {trans} | {sens} | "
            f"{clean['spearman_ratio']:.2f} | {flow} | " + " | ".join(sweeps) + " |")


HEADER = ("| run | iterations | wall time, CPU, precision | link rotation error s0..w2 (deg) |"
          " link translation error s0..w2 (cm) | sensitivity s0..w2 | Spearman ratio |"
          " flow vs zero flow, clean / noisy | GN 11 tasks, clean | GN 11 tasks, noisy |"
          " GN seed 2026, clean | GN seed 2026, noisy |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--row", nargs=4, action="append", required=True,
                        metavar=("LABEL", "EVAL_DIR", "CHECKPOINT", "SWEEP_PREFIX"))
    args = parser.parse_args(argv)
    print(HEADER)
    for label, eval_dir, checkpoint, prefix in args.row:
        print(row(label, Path(eval_dir), Path(checkpoint), prefix))


if __name__ == "__main__":
    main()
