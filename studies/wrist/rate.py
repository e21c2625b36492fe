"""A servo result as the project's rate rule measures it: eight perturbed sweeps per task set.

    python studies/wrist/rate.py --model runs/wrist_relative/best.pt \\
        --tasks diagrams/tasks.yaml studies/wrist/tasks/tasks_seed4242.yaml \\
        --conditions sim noisy --out outputs/wrist_rate/relative

The eight sweeps of a (task set, condition): fp32 and bf16, each with the encoder's poses
unperturbed and with seeded Gaussian jitter of 1e-6 (seeds 1, 2, 3;
``--servo pose_jitter``): what a reordered sum does to a run near its tolerance. Each
sweep is an ordinary ``scripts/servo_sweep.py`` folder (resumable: rerun to finish);
``rate.md`` and ``rate.json`` in ``--out`` give per set and condition the mean successes
over the eight, their range, the original test's mean, the failure classes summed over
the eight, and the mean final error over the controlled joints of every run.
``--variants`` picks fewer of the eight (e.g. ``fp32 bf16`` for the unperturbed pair).
"""

import argparse
import json
from pathlib import Path

import numpy as np

from sepn_drake.config import DIAGRAMS_DIR
from sepn_drake.experiments import sweep
from sepn_drake.files import write_atomically

VARIANTS = {f"{p}{'' if s is None else f'_j{s}'}": {"runtime.precision": p, **(
    {} if s is None else {"pose_jitter": 1e-6, "pose_jitter_seed": s})}
    for p in ("fp32", "bf16") for s in (None, 1, 2, 3)}


def rate(records_by_variant: dict) -> dict:
    counts = [sum(r["success"] for r in rs) for rs in records_by_variant.values()]
    original = [sum(r.get("success_original", False) for r in rs)
                for rs in records_by_variant.values()]
    every = [r for rs in records_by_variant.values() for r in rs]
    return {"sweeps": len(counts), "tasks": len(every) // max(len(counts), 1),
            "mean": float(np.mean(counts)), "min": int(min(counts)), "max": int(max(counts)),
            "per_sweep": dict(zip(records_by_variant, counts, strict=True)),
            "original_mean": float(np.mean(original)),
            "failures": sweep.failure_counts(every),
            "blind_joints": sweep.blind_joints(every),
            "mean_final_error_deg": float(np.mean([r["final_mean_error_deg"] for r in every])),
            "own_moves": sweep.own_moves_counts(every),
            "time_to_success": sweep.time_to_success(every)}


def markdown(rows: list[dict]) -> str:
    lines = ["| task set | condition | sweeps | successes: mean (range) | original test: "
             "mean | failures over the sweeps: near miss / blind / stopped early | "
             "mean final error (deg) | finisher fired / home; recovery fired / home | "
             "time to success, median / worst (s) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f = r["failures"]
        blind = f" ({', '.join(r['blind_joints'])})" if r["blind_joints"] else ""
        lines.append(f"| {r['tasks_file']} | {r['condition']} | {r['sweeps']} | "
                     f"{r['mean']:.2f}/{r['tasks']} ({r['min']}-{r['max']}) | "
                     f"{r['original_mean']:.2f} | {f['near miss']} / {f['blind']}{blind} / "
                     f"{f['stopped early']} | {r['mean_final_error_deg']:.2f} | "
                     f"{sweep.own_moves_text(r.get('own_moves'))} | "
                     f"{sweep.time_text(r.get('time_to_success'))} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, help="a checkpoint (.pt) or 'oracle'")
    parser.add_argument("--tasks", nargs="+", required=True, help="task set files")
    parser.add_argument("--conditions", nargs="+", default=["sim"],
                        help="station configs in diagrams/ (sim, noisy) or files")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS),
                        choices=list(VARIANTS))
    parser.add_argument("--servo", nargs="*", default=[], metavar="KEY=VALUE",
                        help="servo overrides every sweep shares (e.g. monitor.window=0)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    shared = sweep.parse_overrides(args.servo)
    out = Path(args.out)
    rows = []
    for tasks in args.tasks:
        for condition in args.conditions:
            config = Path(condition)
            if not config.is_file():
                config = DIAGRAMS_DIR / f"{condition}.yaml"
            by_variant = {}
            for variant in args.variants:
                folder = out / Path(tasks).stem / config.stem / variant
                by_variant[variant] = sweep.run_sweep(
                    [args.model], ["gn"], tasks, config, folder, args.workers,
                    servo_overrides={**shared, **VARIANTS[variant]})
            row = {"tasks_file": Path(tasks).name, "condition": config.stem, **rate(by_variant)}
            rows.append(row)
            print(markdown([row]).splitlines()[-1], flush=True)
    out.mkdir(parents=True, exist_ok=True)
    write_atomically(out / "rate.json", json.dumps({"model": args.model, "servo": args.servo,
                                               "rows": rows}, indent=1))
    write_atomically(out / "rate.md", f"model: {args.model}; servo overrides: {args.servo}\n\n"
                                 + markdown(rows))
    print(markdown(rows))


if __name__ == "__main__":
    main()
