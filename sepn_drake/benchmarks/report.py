"""Markdown table of a ``scripts/benchmark.py --json`` file, with the goals beside it.

    python -m sepn_drake.benchmarks.report benchmarks.json
"""

import json
import sys

GOALS = {
    "station_overhead_60x80": "<= 0.25 (station over render-only)",
    "station_overhead_240x320": "<= 0.25",
    "collect_speedup_2workers": ">= 1.7",
    "data_wait_fraction": "< 0.1",
    "data_wait_fraction_recipe": "<= 0.1 (configs/table1_sensor.yaml as written)",
    "control_hz_sepn_wide_240x320": ">= 30 (no bf16 units)",
    "control_hz_sepn_wide_240x320_bf16": ">= 100 (AMX)",
    "control_hz_sepn_60x80": ">= 500",
    "control_hz_sepn_60x80_bf16": ">= 500",
    "control_hz_mpc_sepn_60x80": ">= 30",
    # The closed loop from a 240x320 sensor, simulation and rendering included (issue 29).
    "loop_hz_240x320_to_60x80": ">= 60",
    "loop_hz_240x320_to_120x160": ">= 40",
    # The servo with the goal-relative estimator beside the encoder (issue 33).
    "control_hz_sepn_60x80_goal_relative": ">= 300",
    "loop_hz_240x320_to_60x80_goal_relative": ">= 60",
    # The loop while the finisher moves (issue 39).
    "loop_hz_240x320_to_60x80_own_moves": ">= 60",
    "servo_resize_ms_240x320_to_60x80": "<= 0.5",
    "servo_resize_ms_240x320_to_120x160": "<= 1",
}
for _runtime in ("openvino", "onnxruntime", "compile", "openvino_int8"):
    GOALS[f"control_hz_sepn_wide_240x320_{_runtime}"] = ">= 30 (no bf16 units)"
    GOALS[f"control_hz_sepn_wide_240x320_{_runtime}_bf16"] = ">= 100 (AMX)"
    GOALS[f"control_hz_sepn_60x80_{_runtime}"] = ">= 500"
    GOALS[f"control_hz_sepn_60x80_{_runtime}_bf16"] = ">= 500"
    GOALS[f"pose_error_sepn_60x80_{_runtime}"] = "<= 1e-3 (vs eager fp32)"
    GOALS[f"pose_error_sepn_60x80_{_runtime}_bf16"] = "<= 1e-3 (vs eager fp32)"
GOALS["pose_error_sepn_60x80_bf16"] = "<= 1e-3 (vs eager fp32)"
# int8 has its fast units (VNNI, AMX) on CPUs of either kind.
GOALS["control_hz_sepn_wide_240x320_openvino_int8"] = ">= 100 (AMX), >= 30 (no bf16 units)"


def goal(name: str) -> str:
    if name.startswith("ratio_control_hz_sepn_60x80") and "pointspace" in name:
        return ">= 5"
    return GOALS.get(name, "")


def markdown(results: dict) -> str:
    m = results["machine"]
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores, AMX {m['amx']}, avx512_bf16 "
             f"{m['avx512_bf16']}, torch {m['torch']} ({m['torch_threads']} threads), "
             f"CUDA {m['cuda']}; {results['date']}" + (" (quick)" if results["quick"] else "")
             + (f"; {results['seconds']:.0f} s" if "seconds" in results else ""),
             "", "| benchmark | value | precision | runtime | goal |", "|---|---|---|---|---|"]
    rows = results.get("rows", {})
    for name, value in results["results"].items():
        row = rows.get(name, {})
        note = results.get("notes", {}).get(name)
        lines.append(f"| `{name}` | {value:g}{f' ({note})' if note else ''} | "
                     f"{row.get('precision', '')} | {row.get('runtime', '')} | {goal(name)} |")
    for name, reason in results.get("skipped", {}).items():
        lines.append(f"| `{name}` | skipped: {reason} | | | {goal(name)} |")
    return "\n".join(lines + _roofline(results)) + "\n"


def _roofline(results: dict) -> list[str]:
    """The roofline table: each timed network row's FLOPs, rate and share of the CPU's
    peak measured in the same run (at the row's precision and thread count)."""
    table = results.get("roofline", {})
    if not table:
        return []
    lines = ["", "Peak (the better of a large matmul and a 3x3 convolution): " + "; ".join(
        f"{p['precision']} {p['threads']} thread(s): matmul {p['matmul']:g}, conv3x3 "
        f"{p['conv3x3']:g} GFLOP/s" for p in results.get("peaks", {}).values()),
        "", "| row | GFLOP per pass | GFLOP/s | peak GFLOP/s | share of peak |",
        "|---|---|---|---|---|"]
    for name, f in table.items():
        peak = f"{f['peak_gflops_per_s']:g} ({f['peak_precision']}, {f['threads']} thr)" \
            if "peak_gflops_per_s" in f else "not measured"
        share = f"{f['share_of_peak']:.0%}" if "share_of_peak" in f else ""
        lines.append(f"| `{name}` | {f['gflop']:.4g} | {f['gflops_per_s']:.3g} | {peak} | "
                     f"{share} |")
    return lines


if __name__ == "__main__":
    print(markdown(json.load(open(sys.argv[1]))))
