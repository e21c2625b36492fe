"""Runs the benchmarks by name; ``scripts/benchmark.py`` is its command line."""

import argparse
import dataclasses
import functools
import json
import os
import sys
import time
from collections.abc import Callable

import torch

from ..config import DIAGRAMS_DIR, REPO_ROOT
from ..control.runtimes import FAST_EXTRA, RUNTIMES, calibration_points, missing_packages
from ..experiments import loop_timing
from ..files import WriteError, check_output_file, write_atomically, write_failure
from ..learning import precision as precision_policy
from . import collect, control, models, report, roofline, station

SIM = str(DIAGRAMS_DIR / "sim.yaml")


def machine_info() -> dict:
    model, flags = precision_policy.cpu_info()
    return {"cpu": model, "cores": os.cpu_count(), "amx": "amx_bf16" in flags,
            "avx512_bf16": "avx512_bf16" in flags, "bf16_is_fast": precision_policy.bf16_is_fast(),
            "python": sys.version.split()[0], "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


@dataclasses.dataclass
class Row:
    """One benchmark: ``fn()`` returns its number. ``precision`` and ``runtime`` are those
    it runs in ("-" where no network runs); ``skip`` says why it does not run here."""

    fn: Callable[[], float]
    precision: str = "-"
    runtime: str = "-"
    skip: str | None = None
    # A row timing a network pass in ms: its FLOPs per pass (roofline.py) and the torch
    # threads it runs on, for its GFLOP/s and share of the peak at that thread count.
    flops: Callable[[], int] | None = None
    threads: int = 1
    # A line said beside the number once it is measured (results["notes"][name]).
    note: Callable[[], str] | None = None


def _bf16_skip() -> str | None:
    if precision_policy.bf16_is_fast():
        return None
    return ("no bf16 matrix units (AMX / AVX512-BF16) on this CPU: bf16 is emulated there, "
            "several times slower than fp32")


def _runtime_skip(runtime: str) -> str | None:
    missing = missing_packages(runtime)
    if not missing:
        return None
    return f"{runtime} is not installed (it needs {', '.join(missing)}: {FAST_EXTRA})"


def _skip(*reasons: str | None) -> str | None:
    """Every reason a row does not run here (None where it runs): a bf16 row on a runtime
    that is not installed says both."""
    return "; ".join(r for r in reasons if r) or None


def _precisions(runtime: str) -> tuple[tuple[str, str], ...]:
    """(precision label, row-name suffix) of the rows measured on ``runtime``: fp32 and bf16,
    fp32 only on ONNX Runtime, int8 on "openvino_int8" (its convolutions; the rest fp32)."""
    if runtime == "onnxruntime":
        return (("fp32", ""),)
    if runtime == "openvino_int8":
        return (("int8", ""),)
    return (("fp32", ""), ("bf16", "_bf16"))


def _model_precision(label: str) -> str:
    """The precision to build a row's model in: int8 rows quantise an fp32 model."""
    return "fp32" if label == "int8" else label


@functools.cache
def _calibration(runtime: str, height: int, width: int, data_dir: str | None = None):
    """Calibration point clouds for "openvino_int8" (None for the other runtimes): the
    recorded val split of ``data_dir`` (what the servo calibrates on) where given, else 16
    station renders at random arm positions (never the pose-error rows' test frames)."""
    if runtime != "openvino_int8":
        return None
    if data_dir:
        return calibration_points(data_dir)
    return control.station_clouds(SIM, height, width, 16)


def _station_rows(quick: bool) -> dict[str, Row]:
    n = 20 if quick else 200
    table = {
        "render_fps_60x80": Row(lambda: station.render_fps(SIM, 60, 80, n)),
        "render_fps_240x320": Row(lambda: station.render_fps(SIM, 240, 320, n)),
        "station_fps_60x80": Row(lambda: station.station_fps(SIM, 60, 80, n)),
        "station_fps_240x320": Row(lambda: station.station_fps(SIM, 240, 320, n)),
        # The real-sensor camera: a 240x320 render resized to the model's image.
        "render_resize_fps_240x320_to_60x80": Row(
            lambda: station.render_fps(SIM, 60, 80, n, sensor=(240, 320))),
        "render_resize_fps_240x320_to_120x160": Row(
            lambda: station.render_fps(SIM, 120, 160, n, sensor=(240, 320))),
        "station_fps_240x320_to_60x80": Row(
            lambda: station.station_fps(SIM, 60, 80, n, sensor=(240, 320))),
        # What a pose servo reads: the depth render and the resize alone (issue 29).
        "servo_resize_ms_240x320_to_60x80": Row(
            lambda: station.servo_resize_ms(SIM, 60, 80)),
        "servo_resize_ms_240x320_to_120x160": Row(
            lambda: station.servo_resize_ms(SIM, 120, 160)),
        "servo_camera_fps_240x320_bare_depth": Row(
            lambda: station.servo_camera_fps(SIM, 60, 80, n, bare=True)),
        "servo_camera_fps_240x320_to_60x80": Row(
            lambda: station.servo_camera_fps(SIM, 60, 80, n)),
    }
    frames = 300 if quick else 2400
    table["collect_fps_1worker_60x80"] = Row(lambda: collect.collect_fps(1, SIM, frames))
    table["collect_fps_2workers_60x80"] = Row(lambda: collect.collect_fps(2, SIM, frames))
    # The object scene's recording (pushes, contact, the box's pose): per CPU-second of one
    # recorder, beside the arm-only scene's, in the same run.
    table["collect_cpu_fps_60x80"] = Row(
        lambda: collect.collect_stats(1, SIM, frames)["cpu_fps"])
    table["collect_cpu_fps_60x80_push"] = Row(
        lambda: collect.collect_stats(1, DIAGRAMS_DIR / "push.yaml", frames)["cpu_fps"])
    return table


_POSE_FLOPS = {"60x80": lambda: roofline.pose_flops("narrow", 60, 80),
               "240x320": lambda: roofline.pose_flops("wide", 240, 320)}
_TRAIN_FLOPS = {"60x80": lambda: roofline.train_step_flops("sepn", "narrow", 60, 80, 16),
                "240x320": lambda: roofline.train_step_flops("sepn", "wide", 240, 320, 16)}


def _peak_rows(quick: bool, bf16_skip: str | None) -> dict[str, Row]:
    """The CPU's measured peak at the model rows' thread count (1), fp32 and bf16: the
    same cached measurement the roofline fields of the encoder and training rows use."""
    table = {}
    for precision in ("fp32", "bf16"):
        skip = bf16_skip if precision == "bf16" else None
        for what in ("matmul", "conv3x3"):
            table[f"peak_gflops_{what}_{precision}"] = Row(
                lambda pr=precision, w=what: roofline.peak(pr, 1, quick)[w], precision,
                "eager", skip)
    return table


def _eager_model_rows(steps: int, bf16_skip: str | None) -> dict[str, Row]:
    table = {}
    for precision, last, p in (("fp32", False, ""), ("bf16", True, "_bf16_channels_last")):
        skip = bf16_skip if precision == "bf16" else None
        table[f"train_step_ms_sepn_60x80_b16{p}"] = Row(
            lambda pr=precision, cl=last: models.train_step_ms(
                "sepn", "narrow", 60, 80, 16, pr, cl, steps, 2, threads=1), precision,
            "eager", skip, _TRAIN_FLOPS["60x80"])
        table[f"train_step_ms_sepn_wide_240x320_b16{p}"] = Row(
            lambda pr=precision, cl=last: models.train_step_ms(
                "sepn", "wide", 240, 320, 16, pr, cl, max(2, steps // 5), 1, threads=1),
            precision, "eager", skip, _TRAIN_FLOPS["240x320"])
        table[f"encode_ms_sepn_60x80{p}"] = Row(
            lambda pr=precision, cl=last: models.encode_ms(
                "narrow", 60, 80, pr, cl, 10 * steps, 5, threads=1), precision, "eager", skip,
            _POSE_FLOPS["60x80"])
        table[f"encode_ms_sepn_wide_240x320{p}"] = Row(
            lambda pr=precision, cl=last: models.encode_ms(
                "wide", 240, 320, pr, cl, 3 * steps, 3, threads=1), precision, "eager", skip,
            _POSE_FLOPS["240x320"])
    return table


def _runtime_rows(steps: int, bf16_skip: str | None, data_dir: str | None) -> dict[str, Row]:
    """The pose path on the other runtimes (sepn_drake.control.runtimes), and its accuracy
    against eager fp32 on the trained 60x80 checkpoint (the rule: within 1e-3)."""
    table = {}
    checkpoint = REPO_ROOT / "models" / "checkpoints" / "sepn_cpu_60x80.pt"
    missing = None if checkpoint.exists() else f"{checkpoint} is missing"
    for runtime in RUNTIMES[1:]:
        for precision, p in _precisions(runtime):
            p = f"_{runtime}{p}"
            skip = _skip(_runtime_skip(runtime), bf16_skip if precision == "bf16" else None)
            table[f"encode_ms_sepn_60x80{p}"] = Row(
                lambda pr=precision, rt=runtime: models.encode_ms(
                    "narrow", 60, 80, _model_precision(pr), False, 10 * steps, 5, threads=1,
                    runtime=rt, calibration=_calibration(rt, 60, 80)),
                precision, runtime, skip, _POSE_FLOPS["60x80"])
            table[f"encode_ms_sepn_wide_240x320{p}"] = Row(
                lambda pr=precision, rt=runtime: models.encode_ms(
                    "wide", 240, 320, _model_precision(pr), False, 3 * steps, 3, threads=1,
                    runtime=rt, calibration=_calibration(rt, 240, 320)),
                precision, runtime, skip, _POSE_FLOPS["240x320"])
            table[f"pose_error_sepn_60x80{p}"] = Row(
                lambda pr=precision, rt=runtime: models.pose_error(
                    checkpoint, SIM, rt, _model_precision(pr),
                    _calibration(rt, 60, 80, data_dir)),
                precision, runtime, _skip(skip, missing))
    table["pose_error_sepn_60x80_bf16"] = Row(
        lambda: models.pose_error(checkpoint, SIM, "eager", "bf16"), "bf16", "eager",
        _skip(bf16_skip, missing))
    return table


def _control_rows(quick: bool, bf16_skip: str | None, names) -> dict[str, Row]:
    """Control rates: each resolution's variants measured interleaved in one process (so
    the ratios hold on a drifting machine), 1 thread as the servo runs."""
    table = {}
    variants = {"60x80": {}, "240x320": {}}
    for runtime in ("eager", "openvino", "onnxruntime", "compile", "openvino_int8"):
        for precision, p in _precisions(runtime):
            p = ("" if runtime == "eager" else f"_{runtime}") + p
            skip = _skip(_runtime_skip(runtime), bf16_skip if precision == "bf16" else None)
            rows = {f"control_hz_sepn_60x80{p}": ("60x80", "sepn", "narrow"),
                    f"control_hz_sepn_wide_240x320{p}": ("240x320", "sepn", "wide")}
            if runtime == "eager":
                rows[f"control_hz_pointspace_se3net_60x80{p}"] = ("60x80", "se3net", "narrow")
                if precision == "fp32":
                    # PoseMPC's step (its rollouts on the NumPy transition), interleaved
                    # with Gauss-Newton's (control_hz_sepn_60x80).
                    rows["control_hz_mpc_sepn_60x80"] = ("60x80", "sepn", "narrow", "mpc")
                    # Gauss-Newton to the goal-relative estimator's goal (issue 33): the
                    # estimator runs every step beside the encoder.
                    rows["control_hz_sepn_60x80_goal_relative"] = ("60x80", "sepn", "narrow",
                                                                   "goal_relative")
                    # The flow net servos in fp32 only: its controls enter before the bf16
                    # decoder, and the finite-difference Jacobian drowns in bf16 rounding
                    # (servo_models.PointSpaceModel).
                    rows["control_hz_pointspace_flow_60x80"] = ("60x80", "flow", "narrow")
            for name, (group, kind, channels, *method) in rows.items():
                table[name] = Row(lambda g=group, nm=name: _rates(g)[nm], precision, runtime,
                                  skip)
                if not skip:
                    variants[group][name] = (kind, channels, _model_precision(precision),
                                             runtime, *method)

    @functools.cache
    def _rates(group):
        h, w = (int(x) for x in group.split("x"))
        chosen = {n: v for n, v in variants[group].items() if names is None or n in names}
        return control.control_rates(SIM, chosen, h, w, 5 if quick else 50, 3 if quick else 5)

    return table


def _loop_rows(quick: bool) -> dict[str, Row]:
    """The closed loop as the user sees it, per servo period (loop_timing.closed_loop_parts):
    a 240x320 sensor feeding the 60x80 and the 120x160 model, each part's ms, the loop's
    rate (its goals in ``report.GOALS``) with the part that bounds it, the
    sensor's control rate without simulation (render + resize + step) and the rate where a
    real camera delivers the image (resize + step). One measurement per resolution, shared
    by its rows; the servo's default precision ("auto")."""
    table = {}
    frames = 5 if quick else 50

    @functools.cache
    def parts(h, w, goal_relative=False):
        return loop_timing.closed_loop_parts(SIM, h, w, (240, 320), frames,
                                             goal_relative=goal_relative)

    def bound(h, w, goal_relative=False):
        p = parts(h, w, goal_relative)
        return f"bounded by {p['bound']} ({p[p['bound']] / p['total']:.0%} of the period)"

    for h, w, extra in ((60, 80, False), (120, 160, False), (60, 80, True)):
        res = f"240x320_to_{h}x{w}" + ("_goal_relative" if extra else "")
        names = (*loop_timing.LOOP_PARTS, "goal_relative", "total") if extra else \
            (*loop_timing.LOOP_PARTS, "total")
        for part in names:
            table[f"loop_ms_{part}_{res}"] = Row(
                lambda h=h, w=w, p=part, e=extra: parts(h, w, e)[p], "auto", "eager")
        for name, key in (("loop_hz", "total"), ("sensor_control_hz", "sensor"),
                          ("real_camera_control_hz", "real_camera")):
            table[f"{name}_{res}"] = Row(lambda h=h, w=w, k=key, e=extra: 1000 / parts(h, w, e)[k],
                                         "auto", "eager")
        table[f"loop_hz_{res}"].note = lambda h=h, w=w, e=extra: bound(h, w, e)
    # The loop while the finisher (own_moves) moves: its rate, the finisher's share of a
    # period, and the ms of a period that fits the read-out.
    own = functools.cache(lambda: loop_timing.own_moves_parts(
        SIM, 60, 80, (240, 320), 90 if quick else 300))  # a round is ~65 periods
    for part in (*loop_timing.OWN_MOVES_PARTS, "total", "fit"):
        table[f"loop_ms_{part}_240x320_to_60x80_own_moves"] = Row(
            lambda p=part: own()[p], "-", "-")
    table["loop_hz_240x320_to_60x80_own_moves"] = Row(lambda: 1000 / own()["total"], "-", "-")
    table["loop_hz_240x320_to_60x80_own_moves"].note = lambda: (
        f"the finisher's step {own()['share']:.0%} of the mean period")
    return table


def benchmarks(quick: bool, data_dir: str | None = None,
               names: list[str] | None = None) -> dict[str, Row]:
    """name -> Row. ``names``: the rows that will run (the interleaved control groups
    measure only those), default all."""
    bf16_skip = _bf16_skip()
    steps = 3 if quick else 20
    table = {**_station_rows(quick), **_peak_rows(quick, bf16_skip),
             **_eager_model_rows(steps, bf16_skip),
             **_runtime_rows(steps, bf16_skip, data_dir)}
    if data_dir:
        # The Table I recipe's pairs (half of them noisy), read from the shards and from
        # their frame cache (data.frame_cache; built here where missing).
        recipe = str(REPO_ROOT / "configs" / "table1_sensor.yaml")
        # One run alone on the machine: a loader worker on the free core (num_workers 1).
        # "_recipe": the config as written (its data_cache and num_workers).
        for name, cache, workers in (("data_wait_fraction", False, 0),
                                     ("data_wait_fraction_cached", True, 0),
                                     ("data_wait_fraction_cached_1worker", True, 1),
                                     ("data_wait_fraction_recipe", None, None)):
            table[name] = Row(lambda cache=cache, workers=workers: models.data_wait_fraction(
                data_dir, recipe, "sepn", 60, cache=cache, workers=workers), "auto", "eager")
    table.update(_control_rows(quick, bf16_skip, names))
    table.update(_loop_rows(quick))
    return table


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", help="write the results to this file")
    parser.add_argument("--quick", action="store_true", help="few repetitions (smoke test)")
    parser.add_argument("--only", nargs="*", help="run only these benchmarks")
    parser.add_argument("--data", help="recorded shards, for data_wait_fraction")
    args = parser.parse_args(argv)
    if args.json and (problem := check_output_file(args.json)):
        parser.error(f"--json {problem}")
    table = benchmarks(args.quick, args.data, args.only)
    names = args.only or list(table)
    unknown = set(names) - set(table)
    if unknown:
        parser.error(f"unknown benchmarks {sorted(unknown)}; known: {sorted(table)}")
    results = {"machine": machine_info(), "quick": args.quick,
               "date": time.strftime("%Y-%m-%d %H:%M:%S"), "results": {}, "rows": {},
               "skipped": {}, "roofline": {}, "peaks": {}, "notes": {}}
    start = time.perf_counter()
    for name in names:
        row = table[name]
        if row.skip:
            results["skipped"][name] = row.skip
            print(f"{name}: skipped ({row.skip})", flush=True)
            continue
        t = time.perf_counter()
        value = row.fn()
        results["results"][name] = round(float(value), 6 if name.startswith("pose_error")
                                          else 3)
        results["rows"][name] = {"precision": row.precision, "runtime": row.runtime,
                                 "seconds": round(time.perf_counter() - t, 1)}
        target = report.goal(name)
        print(f"{name}: {value:.4g} [{row.precision}, {row.runtime}, "
              f"{time.perf_counter() - t:.0f} s]" + (f" (goal {target})" if target else ""),
              flush=True)
        if row.flops is not None:
            _add_roofline(results, name, row, value, args.quick)
        if row.note is not None:
            results["notes"][name] = row.note()
            print(f"  {results['notes'][name]}", flush=True)
    results["seconds"] = round(time.perf_counter() - start, 1)
    _derived(results["results"])
    print(f"total: {results['seconds']:.0f} s (goal <= 600 s)")
    if args.json:
        try:
            write_atomically(args.json, json.dumps(results, indent=1))
        except WriteError as e:  # a full disk: the measurements are not lost with the file
            print(json.dumps(results), flush=True)
            sys.exit("benchmark.py: error: " + write_failure(
                e, "the results are printed above as one line of JSON (save that line)",
                "to measure again"))


def _add_roofline(results: dict, name: str, row: Row, ms: float, quick: bool) -> None:
    """The roofline fields of a timed network row (results["roofline"][name]), against the
    peak at its precision and thread count, measured now if this run has not yet (int8
    rows: no int8 peak is measured, so FLOPs and GFLOP/s only)."""
    peak = None
    if row.precision in ("fp32", "bf16"):
        peak = roofline.peak(row.precision, row.threads, quick)
        results["peaks"][f"{row.precision}_{row.threads}thread"] = peak
    fields = roofline.roofline(row.flops(), ms, peak)
    results["roofline"][name] = fields
    share = f", {fields['share_of_peak']:.0%} of peak" if peak else ""
    print(f"  {fields['gflop']:.4g} GFLOP, {fields['gflops_per_s']:.3g} GFLOP/s{share}",
          flush=True)


def _derived(r: dict) -> None:
    """Adds (and prints) the numbers made of other rows: station overhead, the speed-up of
    two recorders, and pose-space over point-space control rates."""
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
    # The pose path on another runtime (fp32, as accurate as eager) against the flow net in
    # eager PyTorch: a runtime for the encoder is what this project adds on the pose side.
    pairs += [(f"control_hz_sepn_60x80_{rt}", "control_hz_pointspace_flow_60x80")
              for rt in ("openvino", "compile", "openvino_int8")]
    for a, b in pairs:
        if a in r and b in r:
            name = f"ratio_{a}_over_{b.removeprefix('control_hz_')}"
            r[name] = round(r[a] / r[b], 3)
            print(f"{name}: {r[name]:.2f} (goal >= 5)")
