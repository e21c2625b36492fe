"""The paper-scale timings on an accelerator: ``python scripts/gpu_benchmark.py``.

A training step of the wide SE3-Pose-Net at 240x320 (batch 16) and its pose path on one
frame, in fp32 and bf16 autocast, plus one Gauss-Newton servo step (pose path + batched
transition + solve), all on ``device``; CUDA timings synchronise before reading the clock.
"""

import argparse
import json
import time

import torch

from ..config import NUM_JOINTS
from ..control.steps import finite_difference_jacobian, gauss_newton_step
from ..files import check_output_file, write_atomically
from ..learning.models import ModelConfig, build_model
from ..learning.precision import autocast as precision_autocast
from ..learning.train_config import TrainConfig
from ..learning.training import compute_losses
from ..sim import se3_torch
from .models import _batch


def _timed_ms(fn, device, steps, warmup):
    for _ in range(warmup):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    times.sort()
    return 1000 * times[len(times) // 2]


def _measure(precision, device, height, width, channels, steps, warmup) -> dict:
    result = {}
    model = build_model(ModelConfig(kind="sepn", channels=channels, height=height,
                                    width=width)).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    batch = {k: v.to(device) for k, v in _batch(16, height, width, False).items()}
    config = TrainConfig(model=model.config, precision=precision)

    def autocast():
        return precision_autocast(device.type, precision)

    def step():
        with autocast():
            out = model(batch)
        loss = compute_losses(out, batch, config)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    result[f"train_step_ms_sepn_{channels}_{height}x{width}_b16_{precision}"] = \
        _timed_ms(step, device, steps, warmup)
    model.eval()
    points = batch["points"][:1]

    @torch.no_grad()
    def encode():
        with autocast():
            model.poses(points)

    result[f"encode_ms_sepn_{channels}_{height}x{width}_{precision}"] = \
        _timed_ms(encode, device, 3 * steps, warmup)
    with torch.no_grad():
        target = model.poses(points)

    @torch.no_grad()
    def servo_step():
        with autocast():
            poses = model.poses(points)

            def residuals(U):
                U = torch.as_tensor(U, dtype=torch.float32, device=device)
                P = poses.expand(len(U), -1, -1, -1)
                nxt = se3_torch.compose(model.transition(P, U), P)
                return (nxt - target).flatten(1).double().cpu().numpy()

            r0, J = finite_difference_jacobian(residuals, NUM_JOINTS, 1e-3)
            gauss_newton_step(r0, J, 1e-4)

    result[f"control_hz_sepn_{channels}_{height}x{width}_{precision}"] = \
        1000.0 / _timed_ms(servo_step, device, 3 * steps, warmup)
    return result


def run(device_name: str = "cuda", height: int = 240, width: int = 320, channels: str = "wide",
        steps: int = 20, warmup: int = 5) -> dict:
    device = torch.device(device_name)
    torch.manual_seed(0)
    result = {"device": torch.cuda.get_device_name(device) if device.type == "cuda"
              else "cpu", "torch": torch.__version__, "resolution": [height, width],
              "channels": channels}
    for precision in ("fp32", "bf16"):
        result.update(_measure(precision, device, height, width, channels, steps, warmup))
    return result


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--channels", default="wide")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)
    if args.json and (problem := check_output_file(args.json)):
        parser.error(f"--json {problem}")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        parser.error("no CUDA device here; pass --device cpu to try the script on the CPU.")
    result = run(args.device, args.height, args.width, args.channels, args.steps,
                 max(1, args.steps // 4))
    print(json.dumps(result, indent=1))
    if args.json:
        write_atomically(args.json, json.dumps(result, indent=1))
