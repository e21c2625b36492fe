"""Runs the benchmarks by name; ``scripts/benchmark.py`` is its command line."""

import argparse
import json
import os
import sys
import time

from ..config import DIAGRAMS_DIR, REPO_ROOT

SIM = str(DIAGRAMS_DIR / "sim.yaml")


def machine_info() -> dict:
    import torch

    from ..models import cpu_info

    model, flags = cpu_info()

    return {"cpu": model, "cores": os.cpu_count(), "amx": "amx_bf16" in flags,
            "avx512_bf16": "avx512_bf16" in flags, "python": sys.version.split()[0],
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def benchmarks(quick: bool, data_dir: str | None = None) -> dict:
    """name -> zero-argument function returning the measured number."""
    from . import collect, control, models, station

    n = 20 if quick else 200
    k = 5 if quick else 50
    table = {
        "render_fps_60x80": lambda: station.render_fps(SIM, 60, 80, n),
        "render_fps_240x320": lambda: station.render_fps(SIM, 240, 320, n),
        "station_fps_60x80": lambda: station.station_fps(SIM, 60, 80, n),
        "station_fps_240x320": lambda: station.station_fps(SIM, 240, 320, n),
    }
    frames = 300 if quick else 2400
    table["collect_fps_1worker_60x80"] = lambda: collect.collect_fps(1, SIM, frames)
    table["collect_fps_2workers_60x80"] = lambda: collect.collect_fps(2, SIM, frames)
    steps = 3 if quick else 20
    for precision, last, p in (("fp32", False, ""), ("bf16", True, "_bf16_channels_last")):
        table[f"train_step_ms_sepn_60x80_b16{p}"] = lambda pr=precision, cl=last: \
            models.train_step_ms("sepn", "narrow", 60, 80, 16, pr, cl, steps, 2, threads=1)
        table[f"train_step_ms_sepn_wide_240x320_b16{p}"] = lambda pr=precision, cl=last: \
            models.train_step_ms("sepn", "wide", 240, 320, 16, pr, cl, max(2, steps // 5),
                                 1, threads=1)
        table[f"encode_ms_sepn_60x80{p}"] = lambda pr=precision, cl=last: \
            models.encode_ms("narrow", 60, 80, pr, cl, 10 * steps, 5, threads=1)
        table[f"encode_ms_sepn_wide_240x320{p}"] = lambda pr=precision, cl=last: \
            models.encode_ms("wide", 240, 320, pr, cl, 3 * steps, 3, threads=1)
    if data_dir:
        table["data_wait_fraction"] = lambda: models.data_wait_fraction(
            data_dir, str(REPO_ROOT / "configs" / "train_cpu.yaml"), "sepn", 60)
    for precision in ("fp32", "bf16"):
        p = "" if precision == "fp32" else "_bf16"
        table.update({
            f"control_hz_sepn_60x80{p}":
                lambda pr=precision: control.control_hz(SIM, "sepn", "narrow", 60, 80, pr, k),
            f"control_hz_sepn_wide_240x320{p}":
                lambda pr=precision: control.control_hz(SIM, "sepn", "wide", 240, 320, pr, k),
            f"control_hz_pointspace_se3net_60x80{p}":
                lambda pr=precision: control.control_hz(SIM, "se3net", "narrow", 60, 80, pr, k),
        })
    # The flow net servos in fp32 only: its controls enter before the bf16 decoder, and the
    # finite-difference Jacobian drowns in bf16 rounding (servo_models.PointSpaceModel).
    table["control_hz_pointspace_flow_60x80"] = \
        lambda: control.control_hz(SIM, "flow", "narrow", 60, 80, "fp32", k)
    return table


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", help="write the results to this file")
    parser.add_argument("--quick", action="store_true", help="few repetitions (smoke test)")
    parser.add_argument("--only", nargs="*", help="run only these benchmarks")
    parser.add_argument("--data", help="recorded shards, for data_wait_fraction")
    args = parser.parse_args(argv)
    table = benchmarks(args.quick, args.data)
    names = args.only or list(table)
    unknown = set(names) - set(table)
    if unknown:
        parser.error(f"unknown benchmarks {sorted(unknown)}; known: {sorted(table)}")
    results = {"machine": machine_info(), "quick": args.quick,
               "date": time.strftime("%Y-%m-%d %H:%M:%S"), "results": {}}
    for name in names:
        value = table[name]()
        results["results"][name] = round(float(value), 3)
        print(f"{name}: {value:.2f}", flush=True)
    r = results["results"]
    for res in ("60x80", "240x320"):
        if f"render_fps_{res}" in r and f"station_fps_{res}" in r:
            overhead = r[f"render_fps_{res}"] / r[f"station_fps_{res}"] - 1.0
            r[f"station_overhead_{res}"] = round(overhead, 3)
            print(f"station_overhead_{res}: {overhead:.1%} (goal <= 25%)")
    if "collect_fps_1worker_60x80" in r and "collect_fps_2workers_60x80" in r:
        r["collect_speedup_2workers"] = round(
            r["collect_fps_2workers_60x80"] / r["collect_fps_1worker_60x80"], 3)
        print(f"collect_speedup_2workers: {r['collect_speedup_2workers']:.2f}x (goal >= 1.7x)")
    pairs = []  # (pose space, point space): each at its own precision
    for p in ("", "_bf16"):
        pairs += [("control_hz_sepn_60x80" + p, "control_hz_pointspace_flow_60x80"),
                  ("control_hz_sepn_60x80" + p, "control_hz_pointspace_se3net_60x80" + p)]
    for a, b in pairs:
        if a in r and b in r:
            name = f"ratio_{a}_over_{b.removeprefix('control_hz_')}"
            r[name] = round(r[a] / r[b], 3)
            print(f"{name}: {r[name]:.2f} (goal >= 5)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
