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
    "control_hz_sepn_wide_240x320": ">= 100",
    "control_hz_sepn_wide_240x320_bf16": ">= 100",
    "control_hz_sepn_60x80": ">= 500",
    "control_hz_sepn_60x80_bf16": ">= 500",
}


def markdown(results: dict) -> str:
    m = results["machine"]
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores, AMX {m['amx']}, avx512_bf16 "
             f"{m['avx512_bf16']}, torch {m['torch']} ({m['torch_threads']} threads), "
             f"CUDA {m['cuda']}; {results['date']}" + (" (quick)" if results["quick"] else ""),
             "", "| benchmark | value | goal |", "|---|---|---|"]
    for name, value in results["results"].items():
        lines.append(f"| `{name}` | {value:g} | {GOALS.get(name, '')} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(markdown(json.load(open(sys.argv[1]))))
