"""One training loop for all six models, read top to bottom: ``train`` -> ``_train`` (the
loop) -> ``_step`` (one optimiser step) and ``_validate``; then what they call.

``train(config, train_set, val_set, out_dir)`` trains ``config.model`` on frame pairs and
writes into ``out_dir``:

- ``config.yaml``: the resolved ``TrainConfig`` (``train_config.py``);
- ``last.pt`` (every ``checkpoint_every`` iterations and at the end) and ``best.pt`` (lowest
  validation loss): self-describing checkpoints (model config, resolution, camera
  intrinsics, training config, data description) that ``checkpoints.load_model`` rebuilds
  without flags and reads with ``torch.load(weights_only=True)`` (they hold only tensors and
  plain values), written atomically so that a crash or a full disk keeps the previous one;
- ``train_log.csv`` and ``val_log.csv`` (plus TensorBoard events if tensorboard is
  installed; ``train_logs.py``).

A run whose ``out_dir`` holds a ``last.pt`` resumes from it exactly (``run_state.py``):
data order is a function of the iteration number, and the checkpoint carries the
optimiser, scheduler and every random generator's state, so an interrupted and resumed
run follows the same loss curve as an uninterrupted one. Under ``torchrun`` the loop runs
data-parallel (DDP; gloo on CPU, NCCL on GPU); rank 0 validates, logs and writes
checkpoints.

Datasets yield dicts with "points", "next_points" (3, H, W), "control", "joint_angles",
"next_joint_angles" (7,), "flow" (3, H, W), "visible" (H, W) bool, and have
``.intrinsics``, ``.resolution`` (H, W) and ``.metadata`` (as ``FramePairDataset``).
"""

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from ..config import REPO_ROOT, ConfigError, dump_yaml, station_config_from_yaml
from ..data import frame_cache
from ..data.dataset import FramePairDataset
from ..data.shards import ShardError
from ..files import WriteError, write_atomically, write_failure
from ..sim import se3_torch
from ..task_set import load_tasks
from . import losses
from .checkpoints import CheckpointError, save_checkpoint
from .models import KINDS, set_iteration
from .pose_resolution import pose_resolution, render_near_goals
from .precision import autocast, cpu_info, training_precision
from .run_state import Run, TrainResult, distributed, save_last, set_rng_state, training_device
from .train_config import TrainConfig, load_train_config
from .train_logs import TrainLogs, gradient_groups, gradient_norms


class TrainingDiverged(RuntimeError):
    pass


# ----------------------------------------------------------------------------------------
# The loop


def training_datasets(config: TrainConfig, root, skip_bad: bool = False,
                      progress: bool = True):
    """The training and validation splits of the shards in ``root`` as ``config`` reads
    them: its frame step, its noisy-pair mix (training only) and its frame cache, built
    first where missing."""
    if config.data_cache:
        frame_cache.build(root, workers=max(1, config.num_workers), progress=progress)
    noise = config.depth_noise if config.depth_noise_fraction > 0 else None
    train_set = FramePairDataset(root, split="train", step=config.frame_step,
                                 skip_bad=skip_bad, depth_noise=noise,
                                 noise_fraction=config.depth_noise_fraction,
                                 noise_seed=config.seed, cache=config.data_cache)
    val_set = FramePairDataset(root, split="val", step=config.frame_step, skip_bad=skip_bad,
                               cache=config.data_cache)
    return train_set, val_set


def train(config: TrainConfig, train_set, val_set, out_dir, progress: bool = True) -> TrainResult:
    config.validate()
    check_dataset(train_set, config, "training")
    check_dataset(val_set, config, "validation")
    if tuple(train_set.resolution) != tuple(val_set.resolution):
        raise ValueError("the training and validation data differ in resolution")
    out_dir = Path(out_dir)
    rank, world, started_group = distributed(training_device(config))
    try:
        return _train(config, train_set, val_set, out_dir, rank, world, progress)
    finally:
        if started_group:
            dist.destroy_process_group()


def _resolve_precision(config: TrainConfig) -> TrainConfig:
    """``config`` with "auto" precision replaced by the policy's choice for this run's
    device (``precision.training_precision``), channels-last with bf16."""
    if config.precision != "auto":
        return config
    precision = training_precision("auto", training_device(config).type)
    return dataclasses.replace(config, precision=precision, channels_last=precision == "bf16")


def _train(config, train_set, val_set, out_dir, rank, world, progress) -> TrainResult:
    requested, config = config, _resolve_precision(config)
    torch.set_flush_denormal(True)  # denormals slow the convolutions several times
    if config.threads:
        torch.set_num_threads(config.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    run = Run(config, requested, train_set, out_dir, rank, world)
    run.renders = _resolution_renders(config, train_set) if run.lead else None
    run.resume(train_set)
    if run.start >= config.iterations:
        if run.lead:
            print(f"{out_dir} has already reached {run.start} iterations")
        return run.result(run.start)
    if run.lead:
        write_atomically(out_dir / "config.yaml", dump_yaml(requested))
        print(f"precision: {config.precision}"
              f"{' + channels-last' if config.channels_last else ''} ({cpu_info()[0]})")
    net = run.model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            run.model, device_ids=[run.device.index] if run.device.type == "cuda" else None)
    batches, val_loader = _loaders(run, train_set, val_set)
    if run.rng_states is not None:  # after the loader has started, so nothing disturbs them
        set_rng_state(run.rng_states[rank])
    groups = gradient_groups(run.model)
    logs = TrainLogs(out_dir, config.model.num_parts, groups, run.start) if run.lead else None
    bar = tqdm(total=config.iterations, initial=run.start, disable=not (progress and run.lead),
               dynamic_ncols=True)
    t0 = t_log = time.perf_counter()
    waited = 0.0  # seconds spent waiting for data since the last log row
    net.train()
    try:
        for it in range(run.start, config.iterations):
            t_wait = time.perf_counter()
            batch = _to_device(next(batches), run.device, config.channels_last)
            waited += time.perf_counter() - t_wait
            done = it + 1
            log_now = run.lead and (done % config.log_every == 0 or done == config.iterations)
            terms, grads = _step(run, net, batch, it, groups if log_now else None)
            bar.update(1)
            if log_now:
                now = time.perf_counter()
                row = {"iteration": done, "lr": run.optimizer.param_groups[0]["lr"],
                       "seconds": round(now - t0, 3),
                       "data_wait_fraction": round(waited / max(now - t_log, 1e-9), 4),
                       **{k: v.item() for k, v in terms.items()}, **grads}
                t_log, waited = now, 0.0
                logs.train_row(row, grads)
                bar.set_postfix(loss=f"{row['loss']:.4g}")
            if done % config.val_every == 0 or done == config.iterations:
                _validate(run, val_loader, logs, done)
            if done % config.checkpoint_every == 0 or done == config.iterations:
                save_last(run, done)
    finally:
        bar.close()
        if logs:
            logs.close()
    if world > 1:  # each rank's last step updated its own BN statistics: keep rank 0's
        for buffer in run.model.buffers():
            dist.broadcast(buffer, src=0)
    return run.result(config.iterations)


def _loaders(run: Run, train_set, val_set):
    """The training batches from ``run.start`` on (an iterator) and the validation loader
    (``val_batches`` batches spread over the validation split)."""
    config = run.config
    sampler = IterationBatches(len(train_set), config.batch_size, config.seed, run.start,
                               config.iterations, run.rank, run.world)
    loader = DataLoader(train_set, batch_sampler=sampler, num_workers=config.num_workers,
                        pin_memory=run.device.type == "cuda",
                        generator=torch.Generator().manual_seed(config.seed))
    n_val = len(val_set)
    val_indices = np.unique(np.linspace(0, n_val - 1, min(n_val, config.val_batches
                                                          * config.batch_size)).astype(int))
    val_loader = DataLoader(torch.utils.data.Subset(val_set, val_indices.tolist()),
                            batch_size=config.batch_size, num_workers=config.num_workers)
    return iter(loader), val_loader


def _step(run: Run, net, batch: dict, it: int, groups: dict | None) -> tuple[dict, dict]:
    """One optimiser step on ``batch``; returns the loss terms, and the per-part gradient
    norms when ``groups`` is given (a log row's iteration)."""
    set_iteration(run.model, it + run.schedule_offset)
    with autocast(run.device.type, run.config.precision):
        out = net(batch)
    terms = compute_losses(out, batch, run.config)
    loss = terms["loss"]
    finite = torch.isfinite(loss.detach()).float().reshape(1)  # on the device, for NCCL
    if run.world > 1:
        dist.all_reduce(finite, op=dist.ReduceOp.MIN)
    if finite.item() < 1:
        kept = (f"the last good checkpoint, {run.last_path} (iteration {run.last_saved}), is "
                "kept" if run.last_saved is not None else "no checkpoint had been written yet")
        raise TrainingDiverged(
            f"the training loss is {loss.item()} at iteration {it} (loss_3d "
            f"{terms['loss_3d'].item()}); stopping: {kept}. Check the data for NaN/inf "
            "points or flow, or lower the learning rate.")
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grads = gradient_norms(groups) if groups is not None else {}
    if run.config.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(run.model.parameters(), run.config.grad_clip)
    run.optimizer.step()
    run.scheduler.step()
    return terms, grads


def _validate(run: Run, val_loader, logs: TrainLogs | None, done: int) -> None:
    """Rank 0 validates, logs and keeps the best checkpoint (by ``select_by``); every rank
    learns the best."""
    if run.lead:
        metrics = validate(run.model, val_loader, run.config, run.device)
        if run.renders is not None:
            metrics.update(resolution_metrics(run.model, run.renders, run.config, run.device))
        logs.val_row(done, metrics)
        score = metrics["pose_resolution_deg" if run.renders is not None else "loss"]
        if score < run.best_val and done >= run.config.select_from:
            run.best_val, run.best_it = score, done
            save_checkpoint(run.best_path, run.checkpoint(done, metrics))
    if run.world > 1:  # every rank learns the best loss, for its next checkpoint
        shared = [run.best_val, run.best_it]
        dist.broadcast_object_list(shared, src=0)
        run.best_val, run.best_it = shared


# ----------------------------------------------------------------------------------------
# Losses and validation


def compute_losses(out: dict, batch: dict, config: TrainConfig) -> dict:
    visible = batch["visible"] & losses.has_depth(batch["points"])
    loss_3d = losses.normalized_3d_loss(
        out["flow"], batch["flow"], visible, alpha=config.loss_alpha, beta=config.loss_beta,
        motion_threshold=config.motion_threshold, min_moving=config.min_moving)
    result = {"loss": loss_3d, "loss_3d": loss_3d}
    if config.mask_label_weight and "masks" in out:
        loss_mask = losses.mask_label_loss(out["masks"], batch["parts"], batch["points"])
        result["loss_mask"] = loss_mask
        result["loss"] = result["loss"] + config.mask_label_weight * loss_mask
    if "poses" in out:
        loss_pose = losses.pose_consistency_loss(out["poses"], out["deltas"], out["next_poses"],
                                                 config.consistency_trains_transition)
        result["loss_pose"] = loss_pose
        result["loss"] = result["loss"] + config.consistency_weight * loss_pose
        if config.grounding_weight:
            loss_ground = losses.centroid_grounding_loss(out["poses"], out["masks"],
                                                         batch["points"])
            result["loss_ground"] = loss_ground
            result["loss"] = result["loss"] + config.grounding_weight * loss_ground
        if config.link_pose_weight:
            loss_link = 0.5 * (
                losses.link_pose_loss(out["poses"], batch["poses"], config.link_pose_length)
                + losses.link_pose_loss(out["next_poses"], batch["next_poses"],
                                        config.link_pose_length))
            result["loss_link"] = loss_link
            result["loss"] = result["loss"] + config.link_pose_weight * loss_link
        if config.pose_difference_weight:
            loss_diff = losses.pose_difference_loss(out["poses"], out["next_poses"],
                                                    batch["poses"], batch["next_poses"],
                                                    config.link_pose_length)
            result["loss_diff"] = loss_diff
            result["loss"] = result["loss"] + config.pose_difference_weight * loss_diff
        if config.link_relative_weight:
            loss_rel = 0.5 * (losses.relative_link_loss(out["poses"], batch["poses"])
                              + losses.relative_link_loss(out["next_poses"], batch["next_poses"]))
            result["loss_relative"] = loss_rel
            result["loss"] = result["loss"] + config.link_relative_weight * loss_rel
        if config.link_metric_weight:  # both frames of every pair: 2B frames, far apart
            loss_metric = losses.link_metric_loss(
                torch.cat([out["poses"], out["next_poses"]]),
                torch.cat([batch["poses"], batch["next_poses"]]), config.link_metric_share)
            result["loss_metric"] = loss_metric
            result["loss"] = result["loss"] + config.link_metric_weight * loss_metric
    return result


@torch.no_grad()
def validate(model, loader, config: TrainConfig, device) -> dict:
    """Mean losses, pooled flow error (cm^2 per moving pixel, and the zero-flow predictor's)
    and pose-space diagnostics over ``loader``.

    Pose diagnostics (SE3-Pose-Nets): the variance across validation frames of each
    channel's 6-D pose, summed over its 6 numbers; a channel whose variance is ~0 does not
    see the configuration (pose collapse). ``masks_used`` counts channels that own at least
    1% of the pixels with depth.
    """
    was_training = model.training
    model.eval()
    sums, count, err, zero_err, moving_px = {}, 0, 0.0, 0.0, 0
    poses, usage, rot_err, trans_err = [], None, [], []
    trans_sums = [0.0, 0.0]  # |D P_t - P_t+1| and |P_t - P_t+1| summed: the transition's skill
    for batch in loader:
        batch = _to_device(batch, device, config.channels_last)
        with autocast(device.type, config.precision):
            out = model(batch)
        for k, v in compute_losses(out, batch, config).items():
            sums[k] = sums.get(k, 0.0) + v.item() * len(batch["points"])
        count += len(batch["points"])
        valid = losses.has_depth(batch["points"])
        e, n = losses.flow_error_terms(out["flow"], batch["flow"], valid)
        z, _ = losses.flow_error_terms(torch.zeros_like(batch["flow"]), batch["flow"], valid)
        err, zero_err, moving_px = err + e.sum().item(), zero_err + z.sum().item(), \
            moving_px + n.sum().item()
        if "poses" in out:
            poses.append(se3_torch.matrix_to_pose(out["poses"]).cpu())
            predicted = se3_torch.compose(out["deltas"].float(), out["poses"].float())
            trans_sums[0] += (predicted - out["next_poses"]).flatten(2).norm(dim=-1).sum().item()
            trans_sums[1] += (out["poses"] - out["next_poses"]).flatten(2).norm(dim=-1).sum().item()
            if config.link_pose_weight:  # channel k is link k: how far from the truth
                rotation, translation = losses.link_pose_distances(out["poses"], batch["poses"])
                rot_err.append(rotation.cpu())
                trans_err.append(translation.cpu())
        if "masks" in out:
            owner = out["masks"].argmax(1)[valid]
            u = torch.bincount(owner, minlength=out["masks"].shape[1]).cpu()
            usage = u if usage is None else usage + u
    model.train(was_training)
    metrics = {k: v / count for k, v in sums.items()}
    metrics["flow_error"] = err / max(moving_px, 1)
    metrics["zero_flow_error"] = zero_err / max(moving_px, 1)
    if poses:
        var = torch.cat(poses).var(0).sum(-1)  # (K,)
        metrics.update({f"pose_var_{k}": v.item() for k, v in enumerate(var)})
        metrics["pose_var_min"] = var.min().item()
        # 1: the transition predicts the encoder's next poses; 0: no better than no motion.
        metrics["transition_skill"] = 1.0 - trans_sums[0] / max(trans_sums[1], 1e-12)
    if rot_err:
        metrics["link_trans_cm"] = torch.cat(trans_err).mean().item()
        rot = torch.cat(rot_err).mean(0)
        metrics.update({f"link_rot_deg_{j + 1}": v.item() for j, v in enumerate(rot)})
    if usage is not None:
        metrics["masks_used"] = int((usage >= 0.01 * usage.sum()).sum())
    return metrics


@torch.no_grad()
def resolution_metrics(model, renders: dict, config: TrainConfig, device) -> dict:
    """Pose resolution near goals (``pose_resolution``) of the model's poses on the cached
    renders: the mean and worst per-joint RMS degrees and the linear share."""
    was_training = model.training
    model.eval()

    def poses(points, q):
        batch = _to_device({"points": torch.from_numpy(points),
                            "joint_angles": torch.from_numpy(q)}, device, config.channels_last)
        with autocast(device.type, config.precision):
            p = model.poses(batch["points"],
                            batch["joint_angles"] if model.config.joint_angles else None)
        return p.float().cpu().numpy()

    result = pose_resolution(poses, renders)
    model.train(was_training)
    return {"pose_resolution_deg": float(np.mean(result["rms_deg"])),
            "pose_resolution_worst_deg": result["worst_rms_deg"],
            "pose_linear_share": result["linear_share"],
            **{f"pose_rms_deg_{j}": v for j, v in enumerate(result["rms_deg"])}}


def _resolution_renders(config: TrainConfig, train_set) -> dict | None:
    """The near-goal renders best.pt is chosen on, made once by the data's own (clean)
    station; None when best.pt is chosen by the validation loss."""
    if config.select_by != "pose_resolution":
        return None
    station = station_config_from_yaml(train_set.metadata["config_yaml"])
    station.model.cache_dir = ""  # this machine's cache, not the recorder's
    station.noise.enabled = False
    station.recording.noisy_copy = False
    path = Path(config.resolution_tasks)
    goals = [t.goal for t in load_tasks(path if path.is_absolute() else REPO_ROOT / path)]
    return render_near_goals(station, goals[:config.resolution_goals],
                             config.resolution_samples)


# ----------------------------------------------------------------------------------------
# Data


class IterationBatches(Sampler):
    """Index batches for iterations ``start`` .. ``stop - 1``: a fresh permutation each
    epoch, seeded by (seed, epoch), so the data order depends on the iteration number alone
    and a resumed run sees what the uninterrupted one would have. With ``world`` processes,
    each iteration draws one global batch of ``world * batch_size`` and rank r takes its
    r-th slice."""

    def __init__(self, n: int, batch_size: int, seed: int, start: int, stop: int,
                 rank: int = 0, world: int = 1):
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.start, self.stop, self.rank, self.world = start, stop, rank, world
        self.per_epoch = n // (batch_size * world)
        if self.per_epoch == 0:
            raise ValueError(f"the training split has {n} pairs, fewer than one batch of "
                             f"{batch_size * world} ({world} process(es) x {batch_size})")

    def __len__(self) -> int:
        return self.stop - self.start

    def __iter__(self):
        epoch, perm = None, None
        global_batch = self.batch_size * self.world
        for it in range(self.start, self.stop):
            e, j = divmod(it, self.per_epoch)
            if e != epoch:
                epoch = e
                perm = torch.randperm(self.n, generator=torch.Generator().manual_seed(
                    self.seed * 1_000_003 + e))
            lo = j * global_batch + self.rank * self.batch_size
            yield perm[lo:lo + self.batch_size].tolist()


def check_dataset(dataset, config: TrainConfig, name: str) -> None:
    """Refuses an empty dataset or one whose resolution differs from the model's."""
    if len(dataset) == 0:
        raise ValueError(f"the {name} split is empty: no frame pairs to train on")
    want = (config.model.height, config.model.width)
    if tuple(dataset.resolution) != want:
        raise ValueError(f"the {name} data is {dataset.resolution[0]}x{dataset.resolution[1]} "
                         f"but the model config expects {want[0]}x{want[1]}: set model.height "
                         "and model.width in the config, or use matching data")


def _to_device(batch: dict, device, channels_last: bool) -> dict:
    out = {}
    for k, v in batch.items():
        v = v.to(device, non_blocking=True)
        if channels_last and k in ("points", "next_points"):
            v = v.contiguous(memory_format=torch.channels_last)
        out[k] = v
    return out


# The command line (``scripts/train.py``).
TRAIN_USAGE = """Trains one model on recorded frame pairs.

    python scripts/train.py --model sepn --data data/sim --out runs/sepn
    python scripts/train.py --model flow_ja --data data/sim --out runs/flow_ja \\
        --config configs/train_paper.yaml --iterations 1000
    torchrun --nproc_per_node 2 scripts/train.py --model sepn --data data/sim --out runs/sepn

Every setting lives in the config file (``sepn_drake.learning.train_config.TrainConfig``;
default configs/train_cpu.yaml); --model and --iterations override its model.kind and
iterations. A config of your own names the file it builds on (``base: train_cpu.yaml``,
relative to it) and holds only what it changes; without ``base:`` every setting it leaves
out is TrainConfig's default (the paper's recipe).
Running again into the same --out resumes from its last.pt.
"""
DEFAULT_CONFIG = REPO_ROOT / "configs" / "train_cpu.yaml"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=TRAIN_USAGE,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, choices=KINDS)
    parser.add_argument("--data", required=True, type=Path, help="directory of shards")
    parser.add_argument("--out", required=True, type=Path, help="run directory")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--iterations", type=int, help="overrides the config's iterations")
    parser.add_argument("--skip-bad", action="store_true",
                        help="leave out unreadable shards with a warning instead of stopping")
    args = parser.parse_args(argv)
    try:
        config = load_train_config(args.config)
        config.model.kind = args.model
        if args.iterations is not None:
            config.iterations = args.iterations
        config.validate()
        train_set, val_set = training_datasets(config, args.data, args.skip_bad)
        result = train(config, train_set, val_set, args.out)
    except (ConfigError, ShardError, ValueError, CheckpointError, TrainingDiverged) as e:
        print(f"train.py: error: {e}", file=sys.stderr)
        return 1
    except WriteError as e:  # a log or config.yaml (a checkpoint's is a CheckpointError)
        print("train.py: error: " + write_failure(e, "the checkpoints are kept",
                                                  "(a run resumes from its last.pt)"),
              file=sys.stderr)
        return 1
    if result.best_iteration:
        print(f"done: {result.iteration} iterations; best validation score "
              f"{result.best_val_loss:.6g} ({config.select_by}) at iteration "
              f"{result.best_iteration} ({result.best}); last: {result.last}")
    else:
        print(f"done: {result.iteration} iterations, no best.pt yet (select_from "
              f"{config.select_from}); last: {result.last}")
    return 0
