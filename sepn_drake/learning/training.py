"""One training loop for all six models.

``train(config, train_set, val_set, out_dir)`` trains ``config.model`` on frame pairs and
writes into ``out_dir``:

- ``config.yaml``: the resolved ``TrainConfig``;
- ``last.pt`` (every ``checkpoint_every`` iterations and at the end) and ``best.pt`` (lowest
  validation loss): self-describing checkpoints (model config, resolution, camera
  intrinsics, training config, data description) that ``checkpoints.load_model`` rebuilds
  without flags and reads with ``torch.load(weights_only=True)`` (they hold only tensors and
  plain values), written atomically so that a crash or a full disk keeps the previous one;
- ``train_log.csv`` and ``val_log.csv`` (plus TensorBoard events if tensorboard is installed).

A run whose ``out_dir`` holds a ``last.pt`` resumes from it exactly: data order is a
function of the iteration number, and the checkpoint carries the optimiser, scheduler and
every random generator's state, so an interrupted and resumed run follows the same loss
curve as an uninterrupted one. Under ``torchrun`` the loop runs data-parallel (DDP; gloo on
CPU, NCCL on GPU); rank 0 validates, logs and writes checkpoints.

Datasets yield dicts with "points", "next_points" (3, H, W), "control", "joint_angles",
"next_joint_angles" (7,), "flow" (3, H, W), "visible" (H, W) bool, and have
``.intrinsics``, ``.resolution`` (H, W) and ``.metadata`` (as ``FramePairDataset``).
"""

import csv
import dataclasses
import hashlib
import math
import os
import random
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from ..config import REPO_ROOT, NoiseConfig, dump_yaml, load_yaml
from ..data import frame_cache
from ..data.dataset import FramePairDataset
from ..sim import se3_torch
from ..sim.baxter_model import NUM_JOINTS
from . import losses, models
from .checkpoints import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    CheckpointMismatch,
    check_checkpoint,
    intrinsics_dict,
    load_checkpoint,
    plain,
    save_checkpoint,
)
from .models import ModelConfig, build_model, set_iteration
from .pose_resolution import CONTROLLED_JOINTS, pose_resolution


@dataclasses.dataclass
class TrainConfig:
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    iterations: int = 100000
    batch_size: int = 16  # per process
    learning_rate: float = 1e-4
    weight_decay: float = 1e-4
    # "adamw": weight decay decoupled from Adam's step; "adam": weight decay added to the
    # gradient (L2), as PyTorch's Adam does. Under "adam" a layer whose loss gradient is
    # far below weight_decay * w shrinks by ~learning_rate per step whatever its size (the
    # baselines' weakly driven control paths: docs/results.md).
    optimizer: str = "adamw"
    # The learning rate is multiplied by lr_decay at each of these iterations.
    lr_milestones: list[int] = dataclasses.field(default_factory=lambda: [75000])
    lr_decay: float = 0.1
    # Beyond the paper: clip the gradient's global L2 norm to this before each step (0 = off).
    grad_clip: float = 0.0
    # L = L_x + consistency_weight * L_p (gamma; the paper's 10).
    consistency_weight: float = 10.0
    # Beyond the paper: weight of the loss tying each pose's translation to its mask's
    # centroid (losses.centroid_grounding_loss; 0 = off, the paper's recipe).
    grounding_weight: float = 0.0
    # Beyond the paper: weight of the loss tying pose channels 1..7 to the links' true
    # poses at t and t+s (losses.link_pose_loss; 0 = off, the paper's recipe), with
    # translations measured in units of link_pose_length metres.
    link_pose_weight: float = 0.0
    link_pose_length: float = 0.1
    # Beyond the paper: weight of the loss tying the change of pose channels 1..7 between a
    # pair's frames to the links' true change (losses.pose_difference_loss; 0 = off).
    pose_difference_weight: float = 0.0
    # Beyond the paper (privileged link poses): weight of the loss tying each pose
    # channel's rotation relative to its parent channel to the link's relative to its
    # parent, so that each joint counts once (losses.relative_link_loss; 0 = off).
    link_relative_weight: float = 0.0
    # Beyond the paper (privileged link poses): weight of the hinge that keeps the
    # encoder's relative rotations of any two frames of a batch at least link_metric_share
    # times as far apart as the true ones (losses.link_metric_loss; 0 = off).
    link_metric_weight: float = 0.0
    link_metric_share: float = 0.5
    # Beyond the paper: weight of the cross-entropy tying mask channel k to link k's true
    # pixels (losses.mask_label_loss; 0 = off, the paper's self-supervised masks).
    mask_label_weight: float = 0.0
    # Beyond the paper: the consistency loss also trains the transition net (the original
    # detaches the deltas there; see losses.pose_consistency_loss).
    consistency_trains_transition: bool = False
    # Beyond the paper (a data mix for the noisy sensor): the share of training pairs whose
    # depth images get ``depth_noise``'s structured-light depth model on loading (dataset
    # .FramePairDataset); validation stays clean. 0 = off.
    depth_noise_fraction: float = 0.0
    depth_noise: NoiseConfig = dataclasses.field(
        default_factory=lambda: NoiseConfig(enabled=True))
    # A checkpoint whose weights start this run (fine-tuning); '' = random initialisation.
    # Its model settings must equal this run's.
    init_from: str = ""
    # Normalised 3D loss: alpha |f| + beta per dimension; N counts points moving more than
    # motion_threshold (m), at least min_moving.
    loss_alpha: float = 0.5
    loss_beta: float = 1e-3
    motion_threshold: float = 2.5e-3
    min_moving: int = 100
    # Frames between the two of a pair (2 at 30 Hz in the paper).
    frame_step: int = 2
    num_workers: int = 0
    # Read the pairs from the data's frame cache (data.frame_cache: the shards' values,
    # uncompressed and memory-mapped; scripts/train.py builds what is missing): the same
    # batches without inflating every frame.
    data_cache: bool = False
    val_every: int = 1000
    # Validation frame pairs: val_batches batches spread over the validation split.
    val_batches: int = 20
    # What best.pt is chosen by: "val_loss", or "pose_resolution" (SE3-Pose-Nets: the mean
    # over the six controlled joints of the RMS degrees they are recovered to from the
    # poses near the first resolution_goals goals of resolution_tasks, a development task
    # set, rendered once by the data's own station; pose_resolution.py).
    select_by: str = "val_loss"
    # No best.pt before this many iterations: an early encoder can resolve poses locally
    # (a smooth function of a smooth image) while its pose space is still wrong far out.
    select_from: int = 0
    resolution_tasks: str = "diagrams/tasks_dev_seed8.yaml"
    resolution_goals: int = 8
    resolution_samples: int = 16
    checkpoint_every: int = 1000
    log_every: int = 10
    seed: int = 0
    # "auto" (bf16 + channels-last where the CPU has bf16 matrix units, else fp32 in the
    # default layout), "fp32", or "bf16": convolutions under bf16 autocast (heads and SE(3)
    # stay fp32). A run records what it used (checkpoint "precision_used").
    precision: str = "auto"
    # Channels-last memory layout; only read when precision is "fp32" or "bf16".
    channels_last: bool = False
    # torch threads per process (0: torch's default).
    threads: int = 0
    # "auto" (CUDA when present), "cpu" or "cuda".
    device: str = "auto"

    def validate(self) -> None:
        self.model.validate()
        models.check_precision(self.precision)
        if self.optimizer not in ("adam", "adamw"):
            raise ValueError(f"optimizer {self.optimizer!r} is not 'adam' or 'adamw'")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device {self.device!r} is not 'auto', 'cpu' or 'cuda'")
        if not 0.0 < self.link_metric_share <= 1.0:
            raise ValueError(f"link_metric_share must be in (0, 1], got {self.link_metric_share}")
        if (self.link_relative_weight or self.link_metric_weight) and not self.link_pose_weight:
            raise ValueError("link_relative_weight and link_metric_weight shape the grounded "
                             "pose channels: they need link_pose_weight > 0 as well")
        if not 0.0 <= self.depth_noise_fraction <= 1.0:
            raise ValueError(f"depth_noise_fraction must be in [0, 1], got "
                             f"{self.depth_noise_fraction}")
        if self.select_by not in ("val_loss", "pose_resolution"):
            raise ValueError(f"select_by must be 'val_loss' or 'pose_resolution', got "
                             f"{self.select_by!r}")
        if self.select_by == "pose_resolution" and self.model.kind not in ("sepn", "sepn_ja"):
            raise ValueError("select_by: pose_resolution needs a model with poses (sepn, "
                             f"sepn_ja), not {self.model.kind!r}")
        if self.grad_clip < 0:
            raise ValueError(f"grad_clip must be 0 (off) or positive, got {self.grad_clip}")
        for name in ("iterations", "batch_size", "val_every", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")


# What runs whose config predates a setting used (their checkpoints lack the key).
LEGACY_DEFAULTS = {"optimizer": "adam"}

# Settings that may differ when a run is resumed: they do not change what is computed.
RESUMABLE_CHANGES = {"iterations", "num_workers", "threads", "log_every", "device",
                     "data_cache"}


def load_train_config(path) -> TrainConfig:
    """``path`` (over its ``base:`` chain, if any), checked."""
    config = load_yaml(path, TrainConfig)
    config.validate()
    return config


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


class TrainingDiverged(RuntimeError):
    pass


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


def describe_data(dataset) -> dict:
    """A JSON-friendly description of a dataset for checkpoints: its metadata, with arrays
    as lists and long strings (e.g. the collection config) replaced by a short hash."""
    metadata = {k: "sha256:" + hashlib.sha256(v.encode()).hexdigest()[:16]
                if isinstance(v, str) and len(v) > 200 else v
                for k, v in dict(dataset.metadata).items()}
    return {**plain(metadata, "data"), "pairs": len(dataset)}


def _to_device(batch: dict, device, channels_last: bool) -> dict:
    out = {}
    for k, v in batch.items():
        v = v.to(device, non_blocking=True)
        if channels_last and k in ("points", "next_points"):
            v = v.contiguous(memory_format=torch.channels_last)
        out[k] = v
    return out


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
        with _autocast(config, device):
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


def _autocast(config: TrainConfig, device):
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=config.precision == "bf16")


# ----------------------------------------------------------------------------------------
# Random states (what last.pt carries to resume exactly; the files: checkpoints.py)


def _rng_state() -> dict:
    # numpy's key array as a list: an array would need a full unpickle to load.
    kind, keys, position, has_gauss, gauss = np.random.get_state()
    state = {"torch": torch.get_rng_state(),
             "numpy": [kind, keys.tolist(), position, has_gauss, gauss],
             "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(tuple(state["numpy"]))  # a list or (older runs) an array of keys
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# ----------------------------------------------------------------------------------------
# Logs


def gradient_groups(model) -> dict[str, list]:
    """The model's parameters by part (encoder, decoders, heads, and each embedding of the
    vector inputs), for the training log's gradient norms: a part whose norm falls to ~0
    has stopped learning (docs/results.md: the baselines' control paths)."""
    groups: dict[str, list] = {}
    for name, p in model.named_parameters():
        parts = name.split(".")
        nested = parts[0] in ("inputs", "pose_inputs", "transition")
        groups.setdefault(".".join(parts[:2] if nested else parts[:1]), []).append(p)
    return groups


def gradient_norms(groups: dict[str, list]) -> dict[str, float]:
    """{"grad_<part>": L2 norm of that part's gradients} after a backward pass."""
    return {f"grad_{k}": torch.linalg.vector_norm(torch.stack(
        [p.grad.detach().float().norm() for p in ps if p.grad is not None] or
        [torch.zeros(())])).item() for k, ps in groups.items()}


class CsvLog:
    """A CSV file of rows keyed by "iteration"; on resume, rows after ``keep_until`` (written
    after the checkpoint being resumed) are dropped."""

    def __init__(self, path: Path, fields: list[str], keep_until: int | None):
        self.path, self.fields = path, fields
        rows = []
        if keep_until is not None and path.exists():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= keep_until]
        with open(path, "w", newline="") as f:
            writer = csv.DictWriter(f, fields)
            writer.writeheader()
            writer.writerows(rows)

    def write(self, row: dict) -> None:
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, self.fields, restval="", extrasaction="ignore").writerow(row)


def _tensorboard(out_dir: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        print("tensorboard is not installed: logging to CSV only")
        return None
    return SummaryWriter(str(out_dir / "tensorboard"))


# ----------------------------------------------------------------------------------------
# The loop


@dataclasses.dataclass
class TrainResult:
    model: torch.nn.Module  # the trained model (unwrapped from DDP), in train mode
    iteration: int
    best_val_loss: float
    best_iteration: int
    last: Path
    best: Path


def _distributed(device) -> tuple[int, int, bool]:
    """(rank, world size, whether this call started the process group)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return 0, 1, False
    started = not dist.is_initialized()
    if started:
        if device.type == "cuda":  # NCCL collectives use the current device
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return dist.get_rank(), world, started


def _device(config: TrainConfig):
    if config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available()):
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device("cpu")


def train(config: TrainConfig, train_set, val_set, out_dir, progress: bool = True) -> TrainResult:
    config.validate()
    check_dataset(train_set, config, "training")
    check_dataset(val_set, config, "validation")
    if tuple(train_set.resolution) != tuple(val_set.resolution):
        raise ValueError("the training and validation data differ in resolution")
    out_dir = Path(out_dir)
    rank, world, started_group = _distributed(_device(config))
    try:
        return _train(config, train_set, val_set, out_dir, rank, world, progress)
    finally:
        if started_group:
            dist.destroy_process_group()


def resolve_precision(config: TrainConfig) -> TrainConfig:
    """``config`` with "auto" precision replaced by what this CPU runs fastest (fp32 on
    CUDA)."""
    if config.precision != "auto":
        return config
    precision = "fp32" if _device(config).type == "cuda" else models.resolve_precision("auto")
    return dataclasses.replace(config, precision=precision, channels_last=precision == "bf16")


class _Run:
    """One training run in progress: model, optimiser and scheduler, where it starts, the
    best validation loss so far, and the description its checkpoints carry."""

    def __init__(self, config: TrainConfig, requested: TrainConfig, train_set, out_dir: Path,
                 rank: int, world: int):
        self.config, self.requested, self.out_dir = config, requested, out_dir
        self.rank, self.world, self.lead = rank, world, rank == 0
        self.device = _device(config)
        self.last_path, self.best_path = out_dir / "last.pt", out_dir / "best.pt"
        torch.manual_seed(config.seed + rank)
        np.random.seed(config.seed + rank)
        random.seed(config.seed + rank)
        self.model = build_model(config.model).to(self.device)
        if config.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        optimizer = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW}[config.optimizer]
        self.optimizer = optimizer(self.model.parameters(), lr=config.learning_rate,
                                   weight_decay=config.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.MultiStepLR(
            self.optimizer, config.lr_milestones, config.lr_decay)
        self.description = {
            "format": CHECKPOINT_FORMAT,
            "model_config": dataclasses.asdict(config.model),
            "train_config": dataclasses.asdict(requested),
            "precision_used": {"precision": config.precision,
                               "channels_last": config.channels_last,
                               "cpu": models.cpu_info()[0]},
            "resolution": list(train_set.resolution),
            "intrinsics": intrinsics_dict(train_set.intrinsics),
            "data": describe_data(train_set),
            "torch_version": str(torch.__version__),  # not a TorchVersion: plain types only
        }
        # A fine-tuning run (init_from) continues its source's mask-sharpening schedule.
        self.start, self.best_val, self.best_it, self.schedule_offset = 0, math.inf, 0, 0
        self.rng_states = None
        self.last_saved = None
        self.renders = _resolution_renders(config, train_set) if self.lead else None

    def resume(self, train_set) -> None:
        """Continues from ``last.pt`` where the run has one, else starts from the weights
        of ``init_from`` where given."""
        if self.lead:  # a kill -9 during a checkpoint write leaves its temporary file
            for stale in self.out_dir.glob("*.pt.tmp"):
                stale.unlink(missing_ok=True)
        if self.last_path.exists():
            self._resume_last(train_set)
        elif self.config.init_from:
            self._start_from(self.config.init_from)
        self.last_saved = self.start if self.start > 0 else None

    def _resume_last(self, train_set) -> None:
        # On the CPU, where RNG states live; in full: it is this run's own file.
        checkpoint = load_checkpoint(self.last_path, trusted=True)
        _check_resumable(checkpoint, self.requested, train_set, self.last_path)
        self.model.load_state_dict(checkpoint["model"])
        self.optimizer.load_state_dict(checkpoint["optimizer"])
        self.scheduler.load_state_dict(checkpoint["scheduler"])
        self.start, self.best_val = checkpoint["iteration"], checkpoint["best_val_loss"]
        self.best_it = checkpoint["best_iteration"]
        self.rng_states = checkpoint["rng"]
        self.schedule_offset = checkpoint.get("schedule_offset", 0)
        if len(self.rng_states) != self.world:
            raise CheckpointMismatch(f"{self.last_path} was written by {len(self.rng_states)} "
                                     f"process(es); resume it with as many, not {self.world}")
        if self.lead:
            print(f"resuming {self.out_dir} from iteration {self.start}")

    def _start_from(self, path: str) -> None:
        source = load_checkpoint(path)
        if ({**dataclasses.asdict(ModelConfig()), **source["model_config"]}
                != dataclasses.asdict(self.config.model)):
            raise CheckpointMismatch(
                f"init_from {path} holds a {source['model_config']} model; this "
                f"run trains {dataclasses.asdict(self.config.model)}: they must be equal")
        self.model.load_state_dict(source["model"])
        self.schedule_offset = int(source.get("iteration") or 0) + source.get("schedule_offset", 0)
        if self.lead:
            print(f"starting from the weights of {path} (iteration {source.get('iteration')})")

    def checkpoint(self, iteration: int, metrics=None, rng=None) -> dict:
        return {**self.description, "iteration": iteration, "best_val_loss": self.best_val,
                "best_iteration": self.best_it, "val_metrics": metrics,
                "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(), "rng": rng,
                "schedule_offset": self.schedule_offset}

    def result(self, iteration: int) -> TrainResult:
        return TrainResult(self.model, iteration, self.best_val, self.best_it, self.last_path,
                           self.best_path)


LOSS_FIELDS = ["loss", "loss_3d", "loss_pose", "loss_ground", "loss_link", "loss_diff",
               "loss_mask", "loss_relative", "loss_metric"]


class _Logs:
    """Rank 0's train and validation logs: CSV, plus TensorBoard where it is installed. On
    resume, rows after the resumed checkpoint are dropped."""

    def __init__(self, out_dir: Path, config: TrainConfig, groups: dict, start: int):
        train_fields = (["iteration", *LOSS_FIELDS, "lr", "seconds", "data_wait_fraction"]
                        + [f"grad_{k}" for k in groups])
        val_fields = (["iteration", *LOSS_FIELDS, "flow_error", "zero_flow_error",
                       "pose_var_min", "transition_skill", "masks_used"]
                      + [f"pose_var_{k}" for k in range(config.model.num_parts)]
                      + ["link_trans_cm"]
                      + [f"link_rot_deg_{j}" for j in range(1, NUM_JOINTS + 1)]
                      + ["pose_resolution_deg", "pose_resolution_worst_deg",
                         "pose_linear_share"]
                      + [f"pose_rms_deg_{j}" for j in range(CONTROLLED_JOINTS)])
        keep = start if start > 0 else None
        self.train = CsvLog(out_dir / "train_log.csv", train_fields, keep)
        self.val = CsvLog(out_dir / "val_log.csv", val_fields, keep)
        self.board = _tensorboard(out_dir)

    def train_row(self, row: dict, terms: dict, grads: dict) -> None:
        self.train.write(row)
        if self.board:
            for k, v in terms.items():
                self.board.add_scalar(f"train/{k}", v.item(), row["iteration"])
            for k, v in grads.items():
                self.board.add_scalar(f"gradients/{k.removeprefix('grad_')}", v,
                                      row["iteration"])

    def val_row(self, iteration: int, metrics: dict) -> None:
        self.val.write({"iteration": iteration, **metrics})
        if self.board:
            for k, v in metrics.items():
                self.board.add_scalar(f"val/{k}", v, iteration)

    def close(self) -> None:
        if self.board:
            self.board.close()


def _loaders(run: _Run, train_set, val_set):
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


def _step(run: _Run, net, batch: dict, it: int, groups: dict | None) -> tuple[dict, dict]:
    """One optimiser step on ``batch``; returns the loss terms, and the per-part gradient
    norms when ``groups`` is given (a log row's iteration)."""
    set_iteration(run.model, it + run.schedule_offset)
    with _autocast(run.config, run.device):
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


@torch.no_grad()
def resolution_metrics(model, renders: dict, config: TrainConfig, device) -> dict:
    """Pose resolution near goals (``pose_resolution``) of the model's poses on the cached
    renders: the mean and worst per-joint RMS degrees and the linear share."""
    was_training = model.training
    model.eval()

    def poses(points, q):
        batch = _to_device({"points": torch.from_numpy(points),
                            "joint_angles": torch.from_numpy(q)}, device, config.channels_last)
        with _autocast(config, device):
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
    from ..config import station_config_from_yaml
    from ..task_set import load_tasks
    from .pose_resolution import render_near_goals

    station = station_config_from_yaml(train_set.metadata["config_yaml"])
    station.model.cache_dir = ""  # this machine's cache, not the recorder's
    station.noise.enabled = False
    station.recording.noisy_copy = False
    path = Path(config.resolution_tasks)
    goals = [t.goal for t in load_tasks(path if path.is_absolute() else REPO_ROOT / path)]
    return render_near_goals(station, goals[:config.resolution_goals],
                             config.resolution_samples)


def _validate(run: _Run, val_loader, logs: _Logs | None, done: int) -> None:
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


def _save_last(run: _Run, done: int) -> None:
    """``last.pt`` with every rank's random states (a collective: every rank takes part)."""
    rng = [None] * run.world
    if run.world > 1:
        dist.all_gather_object(rng, _rng_state())
    else:
        rng = [_rng_state()]
    if run.lead:
        save_checkpoint(run.last_path, run.checkpoint(done, rng=rng))
    run.last_saved = done


def _train(config, train_set, val_set, out_dir, rank, world, progress) -> TrainResult:
    requested, config = config, resolve_precision(config)
    torch.set_flush_denormal(True)  # denormals slow the convolutions several times
    if config.threads:
        torch.set_num_threads(config.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    run = _Run(config, requested, train_set, out_dir, rank, world)
    run.resume(train_set)
    if run.start >= config.iterations:
        if run.lead:
            print(f"{out_dir} has already reached {run.start} iterations")
        return run.result(run.start)
    if run.lead:
        (out_dir / "config.yaml").write_text(dump_yaml(requested))
        print(f"precision: {config.precision}"
              f"{' + channels-last' if config.channels_last else ''} ({models.cpu_info()[0]})")
    net = run.model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            run.model, device_ids=[run.device.index] if run.device.type == "cuda" else None)
    batches, val_loader = _loaders(run, train_set, val_set)
    if run.rng_states is not None:  # after the loader has started, so nothing disturbs them
        _set_rng_state(run.rng_states[rank])
    groups = gradient_groups(run.model)
    logs = _Logs(out_dir, config, groups, run.start) if run.lead else None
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
                logs.train_row(row, terms, grads)
                bar.set_postfix(loss=f"{row['loss']:.4g}")
            if done % config.val_every == 0 or done == config.iterations:
                _validate(run, val_loader, logs, done)
            if done % config.checkpoint_every == 0 or done == config.iterations:
                _save_last(run, done)
    finally:
        bar.close()
        if logs:
            logs.close()
    if world > 1:  # each rank's last step updated its own BN statistics: keep rank 0's
        for buffer in run.model.buffers():
            dist.broadcast(buffer, src=0)
    return run.result(config.iterations)


def _check_resumable(checkpoint: dict, config: TrainConfig, train_set, path: Path) -> None:
    missing = [k for k in ("iteration", "train_config", "optimizer", "scheduler", "rng")
               if checkpoint.get(k) is None]
    if missing:
        raise CheckpointError(f"{path} cannot resume a run: it lacks {missing} (an "
                              "inference-only export?). Move it away to train from the start.")
    check_checkpoint(checkpoint, train_set.resolution, train_set.intrinsics, where=str(path))
    old, new = checkpoint["train_config"], dataclasses.asdict(config)
    # Settings added after the run began: their value then.
    defaults = dataclasses.asdict(TrainConfig()) | LEGACY_DEFAULTS
    changed = sorted(k for k in new if k not in RESUMABLE_CHANGES
                     and old.get(k, defaults.get(k)) != new[k])
    if changed:
        raise CheckpointMismatch(
            f"{path} belongs to a run with other settings ({', '.join(changed)}: "
            + "; ".join(f"{k} {old.get(k)!r} there vs {new[k]!r} here" for k in changed)
            + "); resume with its config.yaml or train into a new --out directory")
