"""Model benchmarks: a training step, the pose path (encoder + pose head), and how much of
a training step waits for data. Each returns one number.

Timings are medians after a warm-up, on synthetic inputs of the given size (except
``data_wait_fraction``, which trains on recorded data). On a shared CPU pass
``threads=1``: OpenMP threads that compete with other processes for the cores run many
times slower.
"""

import copy
import csv
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ..config import NUM_JOINTS
from ..control.runtimes import pose_encoder
from ..learning.checkpoints import load_model
from ..learning.models import ModelConfig, build_model
from ..learning.precision import autocast
from ..learning.train_config import TrainConfig, load_train_config
from ..learning.training import compute_losses, train, training_datasets
from .control import _observations


def _batch(batch_size: int, height: int, width: int, channels_last: bool) -> dict:
    g = torch.Generator().manual_seed(0)
    points = torch.randn(batch_size, 3, height, width, generator=g) * 0.3
    points[:, 2] += 1.5
    flow = 0.01 * torch.randn(batch_size, 3, height, width, generator=g)
    batch = {"points": points, "next_points": points + flow, "flow": flow,
             "visible": torch.ones(batch_size, height, width, dtype=torch.bool),
             "control": torch.randn(batch_size, NUM_JOINTS, generator=g),
             "joint_angles": torch.randn(batch_size, NUM_JOINTS, generator=g),
             "next_joint_angles": torch.randn(batch_size, NUM_JOINTS, generator=g)}
    if channels_last:
        for k in ("points", "next_points"):
            batch[k] = batch[k].contiguous(memory_format=torch.channels_last)
    return batch


def _model(kind, channels, height, width, channels_last):
    torch.manual_seed(0)
    model = build_model(ModelConfig(kind=kind, channels=channels, height=height, width=width))
    return model.to(memory_format=torch.channels_last) if channels_last else model


def _median_ms(fn, steps: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def train_step_ms(kind: str = "sepn", channels: str = "narrow", height: int = 60,
                  width: int = 80, batch_size: int = 16, precision: str = "fp32",
                  channels_last: bool = False, steps: int = 10, warmup: int = 3,
                  threads: int = 0) -> float:
    """Median ms of one training step (forward, losses, backward, Adam) on batch_size pairs."""
    if threads:
        torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    config = TrainConfig(model=ModelConfig(kind=kind, channels=channels, height=height,
                                           width=width), precision=precision)
    model = _model(kind, channels, height, width, channels_last).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    batch = _batch(batch_size, height, width, channels_last)

    def step():
        with autocast("cpu", precision):
            out = model(batch)
        loss = compute_losses(out, batch, config)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return _median_ms(step, steps, warmup)


def encode_ms(channels: str = "narrow", height: int = 60, width: int = 80,
              precision: str = "fp32", channels_last: bool = False, steps: int = 30,
              warmup: int = 5, threads: int = 0, runtime: str = "eager",
              calibration=None) -> float:
    """Median ms of the SE3-Pose-Net pose path (encoder + pose head) on one frame, on
    ``runtime`` (``sepn_drake.control.runtimes``; "eager" is PyTorch, whose bf16 path
    is channels-last whatever ``channels_last`` says); ``calibration``: point clouds for
    "openvino_int8"."""
    if threads:
        torch.set_num_threads(threads)
    model = _model("sepn", channels, height, width, channels_last and runtime == "eager")
    model.eval()
    points = _batch(1, height, width, channels_last and runtime == "eager")["points"]
    # Every runtime through pose_encoder, eager included: the path the servo runs (eager
    # fp32 is the folded channels-last encoder, eager bf16 autocast + channels-last).
    run = pose_encoder(model, runtime, precision, threads=threads or None,
                       calibration=calibration)
    return _median_ms(lambda: run(points), steps, warmup)


def data_wait_fraction(data_dir, config_path, kind: str = "sepn", iterations: int = 60,
                       cache: bool | None = None, workers: int | None = None) -> float:
    """Share of training-step time spent waiting for the next batch, training ``kind`` on
    the recorded data in ``data_dir`` with the config at ``config_path`` (its noisy-pair
    mix and workers; ``cache`` and ``workers`` override its ``data_cache`` and
    ``num_workers``; first log row, the warm-up, left out). The pairs are the config's,
    as scripts/train.py reads them."""
    config = load_train_config(config_path)
    config.model.kind = kind
    config.iterations = iterations
    config.init_from = ""
    config.select_by = "val_loss"
    config.log_every = max(1, iterations // 6)
    config.val_every = config.checkpoint_every = iterations
    config.val_batches = 1
    if cache is not None:
        config.data_cache = cache
    if workers is not None:
        config.num_workers = workers
    train_set, val_set = training_datasets(config, data_dir, progress=False)
    with tempfile.TemporaryDirectory() as out:
        train(config, train_set, val_set, out, progress=False)
        with open(Path(out) / "train_log.csv", newline="") as f:
            rows = list(csv.DictReader(f))[1:]
    return statistics.mean(float(r["data_wait_fraction"]) for r in rows)


def pose_error(checkpoint, config_path, runtime: str, precision: str,
               calibration=None) -> float:
    """Largest |pose entry| difference between the pose path on ``runtime`` in
    ``precision`` and eager fp32 PyTorch, for the trained ``checkpoint`` on a station
    frame (the start and a moved arm) at the checkpoint's resolution: the runtimes'
    accuracy rule is 1e-3. ``calibration``: point clouds for "openvino_int8"."""
    net, _ = load_model(checkpoint)
    c = net.config
    frames = [(torch.as_tensor(np.asarray(o["point_cloud"]))[None].float(),
               torch.as_tensor(np.asarray(o["joint_angles"]))[None].float()
               if c.joint_angles else None)
              for o in _observations(config_path, c.height, c.width)]
    with torch.no_grad():
        reference = [net.poses(x, q) for x, q in frames]
    run = pose_encoder(copy.deepcopy(net), runtime, precision, calibration=calibration)
    return max(float((run(x, q) - r).abs().max()) for (x, q), r in zip(frames, reference))
