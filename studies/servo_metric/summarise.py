"""The servo comparison's rows from sweep folders: python studies/servo_metric/summarise.py
LABEL=FOLDER ... --out results/servo.json (successes, the original test, failure classes,
mean final error, iterations, per task)."""

import argparse
import collections
import glob
import json
import os

import numpy as np

parser = argparse.ArgumentParser()
parser.add_argument("folders", nargs="+", help="label=sweep folder")
parser.add_argument("--out", required=True)
args = parser.parse_args()
rows = []
for item in args.folders:
    label, folder = item.split("=", 1)
    runs = [json.load(open(f)) for f in sorted(glob.glob(os.path.join(folder, "runs", "*.json")))]
    failures = collections.Counter(r["failure"] for r in runs if not r["success"])
    rows.append({
        "label": label, "folder": os.path.basename(folder.rstrip("/")), "tasks": len(runs),
        "success": sum(r["success"] for r in runs),
        "success_original": sum(bool(r["success_original"]) for r in runs),
        "failures": dict(failures),
        "mean_final_error_deg": round(float(np.mean(
            [r["final_mean_error_deg"] for r in runs])), 3),
        "median_final_w0_deg": round(float(np.median(
            [r["final_joint_error_deg"][4] for r in runs])), 3),
        "mean_iterations": round(float(np.mean([r["iterations"] for r in runs])), 1),
        "per_task": {r["task"]: {"success": r["success"], "failure": r["failure"],
                                 "final_mean_error_deg": round(r["final_mean_error_deg"], 3),
                                 "stop_reason": r["stop_reason"]} for r in runs},
    })
    row = rows[-1]
    print(f"| {label} | {row['success']}/{len(runs)} | {row['success_original']}/{len(runs)} "
          f"| {dict(failures)} | {row['mean_final_error_deg']:.2f} "
          f"| {row['median_final_w0_deg']:.2f} | {row['mean_iterations']} |")
with open(args.out, "w") as fh:
    json.dump(rows, fh, indent=1)
