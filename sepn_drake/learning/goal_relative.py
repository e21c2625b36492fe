"""The goal-relative estimator: reads the current depth image and the goal's together and
gives how far the links are from the goal, where the servo needs it most precisely.

An SE3-Pose-Net's encoder maps each image to poses on its own; near a goal the servo's
error is the difference of two such maps, and the map is bumpy at the scale of a degree
(``studies/goal_relative/README.md``, "The method behind it: the local read-out"). The
depth holds the last degrees (a linear read-out per goal gets w0 to ~0.2 degrees, and no
single map does it for every goal), but which pixels hold them depends on the goal,
so this net reads both images and combines them nonlinearly:

    input   goal depth, current depth, (current - goal) x diff_scale    (3, H, W)
    convs   five 3x3 conv-BN-ReLU blocks, four of stride 2               -> (C, H/16, W/16)
    head    linear -> ReLU -> linear                                      -> 6 x 6 + 6

Outputs, for the links s0..w1 (w2's link moves rigidly with w1 while the servo holds w2):
each link's position difference goal - current in the camera frame (cm) and its rotation
difference log(R_goal R_current^T) (degrees, camera frame), and the six controlled joints'
offsets goal - current (degrees), which say how far the goal is (``servo`` uses the
estimate only where that is small). Privileged labels, training targets only: the links'
true poses and the joint angles of ``data.goal_pairs``.

Trained by ``train`` (a flat loop, top to bottom) on pairs of renders of one goal's group
(``data.goal_pairs``): the goal and a render near it, or two renders near it, either way
round (swapping the images negates every target).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..sim.se3_torch import rotation_to_axis_angle
from .checkpoints import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    load_checkpoint,
    plain,
    save_checkpoint,
)

LINKS = 6  # s0..w1
JOINTS = 6
OUTPUTS = LINKS * 6 + JOINTS
KIND = "goal_relative"
PRIVILEGED = ["link poses in the camera frame (targets)", "joint angles (targets)"]


@dataclasses.dataclass
class EstimatorConfig:
    height: int = 60
    width: int = 80
    channels: list = dataclasses.field(default_factory=lambda: [8, 24, 48, 96, 128])
    hidden: int = 256
    depth_offset: float = 1.1  # metres taken off the depths (the arm's range ~0.8-1.5 m)
    diff_scale: float = 50.0  # the difference channel: 2 cm -> 1
    diff_clip: float = 5.0  # ... clipped (a dropout or the background behind an edge)
    # A fourth channel, the difference at a finer scale (500: 2 mm -> 1), clipped to
    # fine_clip: near the goal a degree of w0 moves the wrist's depth by millimetres. 0: none.
    fine_scale: float = 0.0
    fine_clip: float = 3.0


class GoalRelativeNet(nn.Module):
    def __init__(self, config: EstimatorConfig):
        super().__init__()
        self.config = config
        layers, c_in = [], 4 if config.fine_scale > 0 else 3
        for i, c in enumerate(config.channels):
            layers += [nn.Conv2d(c_in, c, 3, stride=1 if i == 0 else 2, padding=1, bias=False),
                       nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
            c_in = c
        self.convs = nn.Sequential(*layers)
        h, w = config.height, config.width
        for _ in config.channels[1:]:
            h, w = (h + 1) // 2, (w + 1) // 2
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c_in * h * w, config.hidden),
                                  nn.ReLU(inplace=True), nn.Linear(config.hidden, OUTPUTS))
        # channels-last: oneDNN's convolutions with few channels run ~1.5x faster on the CPU
        self.to(memory_format=torch.channels_last)

    def inputs(self, z: torch.Tensor, z_goal: torch.Tensor) -> torch.Tensor:
        """(B, H, W) current and goal depths (m) -> the net's (B, 3 or 4, H, W) input."""
        c = self.config
        channels = [z_goal - c.depth_offset, z - c.depth_offset,
                    ((z - z_goal) * c.diff_scale).clamp(-c.diff_clip, c.diff_clip)]
        if c.fine_scale > 0:
            channels.append(((z - z_goal) * c.fine_scale).clamp(-c.fine_clip, c.fine_clip))
        return torch.stack(channels, dim=1)

    def forward(self, z: torch.Tensor, z_goal: torch.Tensor) -> torch.Tensor:
        """(B, OUTPUTS): per link [dp (cm), dr (deg)] x LINKS, then dq (deg) x JOINTS."""
        x = self.inputs(z, z_goal).contiguous(memory_format=torch.channels_last)
        return self.head(self.convs(x))


def untrained(height: int, width: int) -> GoalRelativeNet:
    """An estimator of the default shape with its initial weights, seeded: for timings
    (its speed does not depend on its weights)."""
    torch.manual_seed(0)
    return GoalRelativeNet(EstimatorConfig(height, width)).eval()


def split_outputs(out: torch.Tensor) -> tuple:
    """(B, OUTPUTS) -> dp (B, LINKS, 3) cm, dr (B, LINKS, 3) deg, dq (B, JOINTS) deg."""
    links = out[:, :LINKS * 6].reshape(-1, LINKS, 6)
    return links[..., :3], links[..., 3:], out[:, LINKS * 6:]


def targets(poses: torch.Tensor, poses_goal: torch.Tensor, q: torch.Tensor,
            q_goal: torch.Tensor) -> torch.Tensor:
    """The true (B, OUTPUTS) from current and goal link poses (B, 7, 3, 4) and joints (B, 7)."""
    p, pg = poses[:, :LINKS], poses_goal[:, :LINKS]
    dp = 100.0 * (pg[..., 3] - p[..., 3])
    dr = torch.rad2deg(rotation_to_axis_angle(pg[..., :3] @ p[..., :3].transpose(-1, -2)))
    dq = torch.rad2deg(q_goal[:, :JOINTS] - q[:, :JOINTS])
    return torch.cat([torch.cat([dp, dr], -1).flatten(1), dq], dim=1)


# --- training ---------------------------------------------------------------------------

@dataclasses.dataclass
class TrainSettings:
    iterations: int = 6000
    batch: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    goal_share: float = 0.5  # of the pairs, the goal itself with a render near it
    far_deg: float = 10.0  # a pair this far apart (any joint) counts far_weight in the loss
    far_weight: float = 0.3
    # Targets clipped to +-target_clip (degrees, cm; 0: not clipped): the servo reads the
    # estimate only near the goal, so far pairs need only say "far", and the net's capacity
    # goes to the last degrees.
    target_clip: float = 0.0
    seed: int = 0
    threads: int = 2
    chunks: int = 0  # the first this many chunks of each training folder (0: every one)
    dev_chunks: int = 0
    log_every: int = 500  # dev errors logged and last.pt written


class PairSampler:
    """Random pairs from goal groups: arrays z (G, N + 1, H, W) with index 0 the goal, q
    (G, N + 1, 7), poses (G, N + 1, 7, 3, 4)."""

    def __init__(self, collections: list[dict]):
        def group(d, key, goal_key):
            return np.concatenate([d[goal_key][:, None], d[key]], axis=1)

        self.z = torch.from_numpy(np.concatenate([group(d, "z", "z_goal") for d in collections]))
        self.q = torch.from_numpy(np.concatenate([group(d, "q", "q_goal") for d in collections]))
        self.poses = torch.from_numpy(np.concatenate(
            [group(d, "poses", "poses_goal") for d in collections]))

    def __len__(self):
        return len(self.z)

    def sample(self, n: int, goal_share: float, generator: torch.Generator):
        G, M = self.z.shape[:2]
        g = torch.randint(G, (n,), generator=generator)
        a = torch.randint(1, M, (n,), generator=generator)
        b = torch.randint(1, M - 1, (n,), generator=generator)
        b = b + (b >= a)  # another member than a
        with_goal = torch.rand(n, generator=generator) < goal_share
        b = torch.where(with_goal, torch.zeros_like(b), b)
        swap = torch.rand(n, generator=generator) < 0.5
        cur, goal = torch.where(swap, b, a), torch.where(swap, a, b)
        return self.batch(g, cur, goal)

    def batch(self, g, cur, goal):
        return (self.z[g, cur], self.z[g, goal],
                targets(self.poses[g, cur], self.poses[g, goal], self.q[g, cur], self.q[g, goal]))


def loss_of(out, target, settings: TrainSettings):
    far = target[:, LINKS * 6:].abs().amax(dim=1) > settings.far_deg
    if settings.target_clip > 0:
        target = target.clamp(-settings.target_clip, settings.target_clip)
    weight = torch.where(far, settings.far_weight, 1.0)
    per = F.smooth_l1_loss(out, target, reduction="none", beta=1.0).mean(dim=1)
    return (weight * per).sum() / weight.sum()


@torch.no_grad()
def near_errors(net, sampler: PairSampler, max_deg: float = 1.0, limit: int = 4000) -> dict:
    """RMS errors (deg) of the joint offsets and of each link's rotation difference on the
    goal paired with every render within ``max_deg`` of it (every joint)."""
    net.eval()
    dq = torch.rad2deg(sampler.q[:, 1:, :JOINTS] - sampler.q[:, :1, :JOINTS]).abs().amax(-1)
    g, cur = torch.nonzero(dq <= max_deg, as_tuple=True)
    g, cur = g[:limit], cur[:limit] + 1
    outs, tgts = [], []
    for i in range(0, len(g), 512):
        z, zg, t = sampler.batch(g[i:i + 512], cur[i:i + 512], torch.zeros_like(g[i:i + 512]))
        outs.append(net(z, zg))
        tgts.append(t)
    err = torch.cat(outs) - torch.cat(tgts)
    _, dr, dq_err = split_outputs(err)
    net.train()
    return {"pairs": len(g),
            "joint_rms_deg": dq_err.pow(2).mean(0).sqrt().tolist(),
            "link_rotation_rms_deg": dr.pow(2).sum(-1).mean(0).sqrt().tolist()}


def train(train_dirs: list[str], dev_dirs: list[str], out: str, settings: TrainSettings,
          config: EstimatorConfig | None = None, stop_after: int | None = None) -> Path:
    """Trains (or resumes, from ``out``/last.pt) and writes ``out``/goal_relative.pt;
    ``stop_after`` ends the run after that iteration's last.pt, as a cut-off would (a
    session's share of a longer run), and returns last.pt."""
    from ..data.goal_pairs import load_pairs  # the data stage reads the pairs

    config = config or EstimatorConfig()
    torch.manual_seed(settings.seed)
    torch.set_num_threads(settings.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sampler = PairSampler([load_pairs(d, settings.chunks or None) for d in train_dirs])
    devs = {Path(d).name: PairSampler([load_pairs(d, settings.dev_chunks or None)])
            for d in dev_dirs}
    net = GoalRelativeNet(config)
    optimizer = torch.optim.AdamW(net.parameters(), lr=settings.lr,
                                  weight_decay=settings.weight_decay)
    warm = max(1, min(200, settings.iterations // 10))  # warm-up, then a cosine to zero
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda i: min(1.0, (i + 1) / warm)
                                                 * 0.5 * (1 + math.cos(math.pi * i /
                                                                       settings.iterations)))
    meta = {
        "format": CHECKPOINT_FORMAT, "model_config": {"kind": KIND, **dataclasses.asdict(config)},
        "resolution": [config.height, config.width], "intrinsics": {},
        "train_settings": dataclasses.asdict(settings),
        "data": {"train": list(train_dirs), "dev": list(dev_dirs), "goals": len(sampler)},
        "privileged_labels": PRIVILEGED, "torch_version": str(torch.__version__)}
    generator = torch.Generator().manual_seed(settings.seed)
    log, start, last = [], 1, out / "last.pt"
    if last.exists():  # a cut-off run resumes exactly where its last.pt left it
        state = load_checkpoint(last, trusted=True)
        other = [k for k in ("train_settings", "model_config", "data")
                 if plain(state.get(k)) != plain(meta[k])]
        if other:
            raise CheckpointError(f"{last} was written by a run with other {', '.join(other)}; "
                                  "give another --out, or delete it to start again")
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["scheduler"])
        generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        log, start = state["log"], state["iteration"] + 1
        print(f"goal_relative: resuming {out} at iteration {start}", flush=True)
    started = time.perf_counter()
    for it in range(start, settings.iterations + 1):
        z, zg, t = sampler.sample(settings.batch, settings.goal_share, generator)
        loss = loss_of(net(z, zg), t, settings)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        if it % settings.log_every == 0 or it == settings.iterations:
            row = {"iteration": it, "loss": float(loss.detach()),
                   "s": round(time.perf_counter() - started)}
            for name, dev in devs.items():
                row[name] = near_errors(net, dev)
            log.append(row)
            print(json.dumps(row), flush=True)
            save_checkpoint(last, {
                **meta, "model": net.state_dict(),
                "optimizer": optimizer.state_dict(), "scheduler": schedule.state_dict(),
                "generator": generator.get_state(), "torch_rng": torch.get_rng_state(),
                "iteration": it, "log": log})
            if stop_after is not None and it >= stop_after:
                return last
    checkpoint = {**meta, "model": net.state_dict(), "iteration": settings.iterations,
                  "log": log}
    path = out / "goal_relative.pt"
    save_checkpoint(path, checkpoint)
    return path


def load_estimator_settings(path) -> tuple[EstimatorConfig, TrainSettings]:
    """The net's config and the training settings of an ``*.estimator_config.yaml`` (what
    a shipped estimator was trained with, beside its checkpoint); a ValueError names the
    file and the key that is not a setting."""
    import yaml

    document = yaml.safe_load(Path(path).read_text()) or {}
    out = []
    for key, schema in (("model_config", EstimatorConfig), ("train_settings", TrainSettings)):
        values = dict(document.get(key) or {})
        values.pop("kind", None)
        names = {f.name for f in dataclasses.fields(schema)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"{path}: {key}.{unknown[0]} is not a setting of {schema.__name__} "
                             f"({', '.join(sorted(names))})")
        out.append(schema(**values))
    return tuple(out)


def load_goal_relative(path) -> tuple[GoalRelativeNet, dict]:
    """The estimator a checkpoint holds, in eval mode (weights only), and the checkpoint."""
    checkpoint = load_checkpoint(path)
    config = checkpoint["model_config"]
    if config.get("kind") != KIND:
        raise CheckpointError(f"checkpoint {path} holds a {config.get('kind')!r} model, not a "
                              f"{KIND} estimator")
    fields = {f.name for f in dataclasses.fields(EstimatorConfig)}
    net = GoalRelativeNet(EstimatorConfig(**{k: v for k, v in config.items() if k in fields}))
    try:
        net.load_state_dict(checkpoint["model"])
    except RuntimeError as e:
        raise CheckpointError(f"checkpoint {path} does not hold the estimator it describes "
                              f"({str(e).splitlines()[0]})") from e
    return net.eval(), checkpoint


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sepn_drake.learning.goal_relative",
        description="Train the goal-relative estimator on goal pairs "
                    "(python -m sepn_drake.data.goal_pairs).")
    parser.add_argument("--data", nargs="+", required=True, help="goal-pair folders to train on")
    parser.add_argument("--dev", nargs="*", default=[], help="goal-pair folders to report on")
    parser.add_argument("--out", required=True)
    for f in dataclasses.fields(TrainSettings):
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default),
                            default=f.default)
    net_fields = [f for f in dataclasses.fields(EstimatorConfig) if f.name not in
                  ("height", "width", "channels")]
    for f in net_fields:
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default),
                            default=f.default, help="the estimator's EstimatorConfig")
    args = parser.parse_args(argv)
    settings = TrainSettings(**{f.name: getattr(args, f.name)
                                for f in dataclasses.fields(TrainSettings)})
    config = EstimatorConfig(**{f.name: getattr(args, f.name) for f in net_fields})
    try:
        path = train(args.data, args.dev, args.out, settings, config)
    except (FileNotFoundError, CheckpointError) as e:
        print(f"goal_relative: {e}", file=sys.stderr)
        return 2
    print(f"goal_relative: wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
