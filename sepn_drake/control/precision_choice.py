"""The servo's ``precision: auto``: the precision that is faster on this CPU, measured.

bf16 matrix units do not make every servo net faster: the 60x80 SE3-Pose-Net's step ran
752 Hz in fp32 against 509 Hz in bf16 on an AMD EPYC with AVX512-BF16, 456 against 387 Hz
on a Xeon with AMX, where the folded fp32 encoder beats bf16 autocast's per-op cost; the
240x320 wide net is three times faster in bf16 there. So for the servo "auto" is decided
per net and input size (``choose``):

1. a rule where one settles it (no timing): fp32 on a runtime that runs fp32 only
   (onnxruntime, openvino_int8), fp32 for a net whose control acts through its
   convolutions (the flow nets: a 1e-3 finite difference drowns in bf16 rounding), fp32 on
   a CPU without bf16 units (AMX or AVX512-BF16: ``precision.bf16_is_fast``; emulated bf16
   is several times slower), fp32 where the timing is switched off (``TIMING_ENV=0``);
2. otherwise measured: a few ms of each candidate's servo call at load, fp32 and bf16 in
   turn (``time_candidates``), the faster kept; the answer is cached per CPU model, torch
   version, net (kind, channels, pose head, input size), runtime and thread count in
   ``<cache dir>/servo_precision.json`` (``config.cache_dir``: ``$SEPN_DRAKE_CACHE`` or
   ``~/.cache/sepn_drake``, where the converted meshes are too), written atomically; an
   unreadable cache is ignored and rewritten. A cached answer is reused, not re-measured,
   so one machine keeps one choice (delete the file to measure again).

Training's "auto" is not this (``learning.precision.training_precision``). What was chosen
and why is a ``PrecisionChoice``; its ``record()`` goes into each servo run's record
(``precision``) and the main job's ``result.json``.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch

from ..config import NUM_JOINTS, cache_dir
from ..files import write_atomically
from ..learning import precision as policy

# "0" (or "off", "false", "no"): "auto" is fp32 without timing (deterministic tests and
# runs that must not depend on a measurement).
TIMING_ENV = "SEPN_DRAKE_PRECISION_TIMING"
# The folder of the measured choices' cache.
CACHE_FILE = "servo_precision.json"
CACHE_FORMAT = 1
CANDIDATES = ("fp32", "bf16")
# Runtimes that run the pose path's convolutions in fp32 (int8) only (runtimes.py).
FP32_ONLY_RUNTIMES = ("onnxruntime", "openvino_int8")


@dataclasses.dataclass(frozen=True)
class PrecisionChoice:
    """What a servo net runs in (``used``), what was asked (``requested``), and how it was
    decided: "set" (asked for explicitly), "rule" (no timing needed or allowed) or
    "measured" (``ms``: median ms of one servo call per candidate; ``cached`` where the
    measurement is an earlier one's, read from the cache)."""

    requested: str
    used: str
    how: str
    why: str
    ms: dict | None = None
    cached: bool = False

    def record(self) -> dict:
        out = {"requested": self.requested, "used": self.used, "how": self.how,
               "why": self.why}
        if self.ms is not None:
            out["ms"] = {k: round(v, 4) for k, v in self.ms.items()}
            out["cached"] = self.cached
        return out


def timing_enabled() -> bool:
    return os.environ.get(TIMING_ENV, "1").strip().lower() not in ("0", "off", "false", "no")


def cache_key(net, runtime: str, threads: int, what: str = "poses") -> str:
    """The cache's key for ``net``'s servo call ``what`` ("poses": the pose path, batch 1;
    "flow": a point-space net's forward on a Gauss-Newton step's batch) on ``runtime``."""
    c = net.config
    return "|".join([policy.cpu_info()[0], f"torch {torch.__version__}", c.kind, c.channels,
                     c.pose_head, f"{c.height}x{c.width}", runtime, f"{threads} threads",
                     what])


def read_cache(path: Path) -> dict:
    """key -> {"used", "ms"} from ``path``; {} where it is missing or unreadable."""
    try:
        document = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(document, dict) or document.get("format") != CACHE_FORMAT \
            or not isinstance(document.get("choices"), dict):
        return {}
    return {k: v for k, v in document["choices"].items() if _valid_entry(v)}


def _valid_entry(entry) -> bool:
    return (isinstance(entry, dict) and entry.get("used") in CANDIDATES
            and isinstance(entry.get("ms"), dict)
            and all(isinstance(v, (int, float)) for v in entry["ms"].values()))


def write_cache(path: Path, key: str, used: str, ms: dict) -> None:
    """Adds ``key``'s choice to the cache at ``path`` (an unreadable one is replaced).
    Best effort: a cache that cannot be written leaves the choice measured, not cached."""
    path = Path(path)
    choices = read_cache(path)
    choices[key] = {"used": used, "ms": {k: float(v) for k, v in ms.items()}}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(path, json.dumps({"format": CACHE_FORMAT, "choices": choices},
                                          indent=1, sort_keys=True))
    except OSError:
        pass


def choose(requested: str, control_path_fp32: bool, key: str,
           time_candidates: Callable[[tuple], dict], cache: Path | None = None,
           bf16_supported: bool | None = None, runtime: str = "eager") -> PrecisionChoice:
    """The servo's precision for a net (module docstring) on ``runtime``.
    ``time_candidates(candidates)`` returns {precision: median ms of one servo call}; it is
    called only where the rules leave the choice open and ``cache`` (default
    ``cache_dir() / CACHE_FILE``) holds no answer under ``key``. ``bf16_supported``:
    default ``precision.bf16_is_fast()``."""
    policy.check_precision(requested, "servo precision")
    if requested != "auto":
        return PrecisionChoice(requested, requested, "set", f"precision {requested} asked for")
    if runtime in FP32_ONLY_RUNTIMES:
        return PrecisionChoice("auto", "fp32", "rule", f"runtime {runtime} runs fp32 only")
    if not control_path_fp32:
        return PrecisionChoice("auto", "fp32", "rule",
                               "the net's control acts through its convolutions: the "
                               "servo's finite difference would drown in bf16 rounding")
    if bf16_supported is None:
        bf16_supported = policy.bf16_is_fast()
    if not bf16_supported:
        return PrecisionChoice("auto", "fp32", "rule",
                               "this CPU has no bf16 units (AMX or AVX512-BF16): bf16 would "
                               "be emulated, slower than fp32; not timed")
    if not timing_enabled():
        return PrecisionChoice("auto", "fp32", "rule",
                               f"the timing is off ({TIMING_ENV}=0): fp32 without measuring")
    cache = Path(cache) if cache is not None else cache_dir() / CACHE_FILE
    entry = read_cache(cache).get(key)
    if entry is not None:
        return PrecisionChoice("auto", entry["used"], "measured",
                               f"{_compare(entry['ms'])} (measured earlier on this CPU, "
                               f"cached in {cache})", dict(entry["ms"]), cached=True)
    ms = {p: float(v) for p, v in time_candidates(CANDIDATES).items()}
    used = min(CANDIDATES, key=lambda p: ms[p])  # a tie keeps fp32, the first
    write_cache(cache, key, used, ms)
    return PrecisionChoice("auto", used, "measured", _compare(ms) + " (measured at load)", ms)


def _compare(ms: dict) -> str:
    faster = min(CANDIDATES, key=lambda p: ms[p])
    return (f"{faster} is faster here: " + " against ".join(
        f"{p} {ms[p]:.3f} ms" for p in sorted(ms, key=lambda p: p != faster)) + " a call")


def interleaved_ms(calls: dict, warmup: int = 3, rounds: int = 5, per_round: int = 3,
                   budget_s: float = 0.05) -> dict:
    """{name: median ms of one call} of the zero-argument ``calls``, each warmed up, then
    timed in turn ``rounds`` times (up to ``per_round`` calls each, fewer where that would
    pass ``budget_s`` a candidate: a slow call is timed ``rounds`` times), so that a
    machine's drift falls on every candidate alike."""
    slowest = 0.0
    for fn in calls.values():
        for _ in range(warmup):
            t = time.perf_counter()
            fn()
        slowest = max(slowest, time.perf_counter() - t)
    per_round = max(1, min(per_round, int(budget_s / (rounds * max(slowest, 1e-9)))))
    times = {name: [] for name in calls}
    for _ in range(rounds):
        for name, fn in calls.items():
            for _ in range(per_round):
                t = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t)
    return {name: 1000 * statistics.median(t) for name, t in times.items()}


def _on_threads(threads: int | None, measure: Callable[[], dict]) -> dict:
    """``measure()`` on the servo's threads (``runtimes.compute_threads``), or as it is."""
    from .runtimes import compute_threads

    with compute_threads(threads) if threads else contextlib.nullcontext():
        return measure()


def pose_path_timer(net, runtime: str = "eager", threads: int | None = None):
    """``time_candidates`` for an SE3-Pose-Net's pose path (the servo's per-frame call,
    batch 1) on ``runtime``: each candidate built on its own copy of ``net``."""
    from .runtimes import _example, pose_encoder

    def time_candidates(candidates) -> dict:
        points, q = _example(net, 1)
        calls = {}
        for p in candidates:
            run = pose_encoder(copy.deepcopy(net).eval(), runtime, p)
            calls[p] = lambda run=run: run(points, q)
        with torch.inference_mode():
            return _on_threads(threads, lambda: interleaved_ms(calls))

    return time_candidates


def flow_timer(net, threads: int | None = None):
    """``time_candidates`` for a point-space net's forward on a Gauss-Newton step's batch
    (the zero control and one per joint)."""
    from .runtimes import Precision, _example

    def time_candidates(candidates) -> dict:
        points, q = _example(net, 1)
        batch_size = NUM_JOINTS + 1
        calls = {}
        for p in candidates:
            model = copy.deepcopy(net).eval()
            precision = Precision(model, p)
            batch = {"points": precision.layout(points).expand(batch_size, -1, -1, -1),
                     "control": torch.zeros(batch_size, net.config.num_joints)}
            if q is not None:
                batch["joint_angles"] = q.expand(batch_size, -1)

            def call(model=model, precision=precision, batch=batch):
                with precision():
                    return model(batch)["flow"].float()

            calls[p] = call
        with torch.inference_mode():
            return _on_threads(threads, lambda: interleaved_ms(calls))

    return time_candidates
