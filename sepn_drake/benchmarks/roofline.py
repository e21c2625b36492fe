"""The roofline: FLOPs per pass of the timed networks, and the CPU's own peak, measured in
the same run.

FLOPs are torch's flop counter (``torch.utils.flop_counter.FlopCounterMode``): the
matrix products and convolutions (forward, and backward for a training step), counted
2 per multiply-add; the elementwise work (BatchNorm, PReLU, pooling, Adam) is not
counted, so the achieved rate is that of the counted work over the whole time. The peak
is the better of a large matmul and a large 3x3 convolution at the same precision and
thread count as the rows it is compared with; a row's share of the peak is its GFLOP/s
over that.
"""

import functools
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from ..control.runtimes import compute_threads
from ..learning.models import ModelConfig
from ..learning.precision import autocast
from ..learning.train_config import TrainConfig
from ..learning.training import compute_losses
from .models import _batch, _model

# The peak's workloads (full run; --quick uses smaller ones, see ``peak``): the issue's.
MATMUL_N = 2048
CONV = (64, 120, 160)  # channels, height, width; kernel 3, batch 1


def count_flops(fn) -> int:
    """FLOPs torch's flop counter sees while ``fn()`` runs."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


@functools.cache
def pose_flops(channels: str, height: int, width: int) -> int:
    """FLOPs of one pose-path pass (encoder + pose head, batch 1): what ``encode_ms``
    times."""
    model = _model("sepn", channels, height, width, False).eval()
    points = _batch(1, height, width, False)["points"]
    with torch.no_grad():
        return count_flops(lambda: model.poses(points))


@functools.cache
def train_step_flops(kind: str, channels: str, height: int, width: int,
                     batch_size: int) -> int:
    """FLOPs of one training step (forward, losses, backward) on ``batch_size`` pairs:
    what ``train_step_ms`` times. Counted at batches 1 and 2 and extrapolated (every
    counted product is affine in the batch), so that the 240x320 wide step is not run at
    batch 16 twice."""
    config = TrainConfig(model=ModelConfig(kind=kind, channels=channels, height=height,
                                           width=width))
    model = _model(kind, channels, height, width, False).train()

    def step(b):
        batch = _batch(b, height, width, False)
        compute_losses(model(batch), batch, config)["loss"].backward()

    one, two = (count_flops(lambda b=b: step(b)) for b in (1, 2))
    return one + (two - one) * (batch_size - 1)


def _median_s(fn, reps: int) -> float:
    fn()  # warm-up: oneDNN builds its kernels on the first call
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _bf16(precision: str):
    return autocast("cpu", precision)


def matmul_gflops(n: int = MATMUL_N, precision: str = "fp32", reps: int = 5) -> float:
    """GFLOP/s of an n x n by n x n matmul (2 n^3 FLOPs), in fp32 or bf16 (autocast)."""
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(n, n, generator=g), torch.randn(n, n, generator=g)
    if precision == "bf16":
        a, b = a.bfloat16(), b.bfloat16()
    with torch.no_grad():
        return 2 * n ** 3 / _median_s(lambda: a @ b, reps) / 1e9


def conv_gflops(channels: int = CONV[0], height: int = CONV[1], width: int = CONV[2],
                precision: str = "fp32", reps: int = 5) -> float:
    """GFLOP/s of a 3x3 "same" convolution, channels -> channels on one height x width
    image; bf16 in autocast + channels-last, as the bf16 rows run."""
    g = torch.Generator().manual_seed(0)
    conv = torch.nn.Conv2d(channels, channels, 3, padding=1, bias=False).eval()
    x = torch.randn(1, channels, height, width, generator=g)
    if precision == "bf16":
        conv = conv.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    flops = 2 * channels * channels * 9 * height * width

    def run():
        with _bf16(precision):
            conv(x)

    with torch.no_grad():
        return flops / _median_s(run, reps) / 1e9


@functools.cache
def peak(precision: str, threads: int, quick: bool = False) -> dict:
    """The CPU's measured rate at ``precision`` ("fp32", "bf16") on ``threads`` torch
    threads: {"matmul": GFLOP/s, "conv3x3": GFLOP/s, "peak": the better, "threads",
    "precision", and the workloads}. Measured once per run (cached). ``quick``: smaller
    workloads (a 1024 matmul, a 60x80 convolution) for smoke runs: a lower peak."""
    n, conv = (1024, (64, 60, 80)) if quick else (MATMUL_N, CONV)
    with compute_threads(threads):
        mm = matmul_gflops(n, precision, 3 if quick else 5)
        cv = conv_gflops(*conv, precision=precision, reps=3 if quick else 5)
    return {"precision": precision, "threads": threads, "matmul": round(mm, 2),
            "conv3x3": round(cv, 2), "peak": round(max(mm, cv), 2),
            "matmul_n": n, "conv3x3_chw": list(conv)}


def roofline(flops: int, ms: float, peak_rate: dict | None) -> dict:
    """A timed row's roofline fields: GFLOP per pass, achieved GFLOP/s (FLOPs over the
    row's median time) and, where a peak was measured for it, the share of that peak."""
    rate = flops / (ms * 1e-3) / 1e9
    out = {"flops": int(flops), "gflop": round(flops / 1e9, 6), "gflops_per_s": round(rate, 3)}
    if peak_rate is not None:
        out.update(peak_gflops_per_s=peak_rate["peak"],
                   peak_precision=peak_rate["precision"], threads=peak_rate["threads"],
                   share_of_peak=round(rate / peak_rate["peak"], 4))
    return out
