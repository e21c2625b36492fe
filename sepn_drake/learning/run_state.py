"""One training run's state, and what makes a resumed run exact.

``Run`` holds the model, optimiser and scheduler, where the run starts, the best
validation score so far and the description its checkpoints carry; it resumes from
``last.pt`` (``check_resumable``: the same settings, data and process count) or starts
from ``init_from``'s weights. ``last.pt`` carries every rank's random generators
(``rng_state``; ``save_last``); the files themselves: ``checkpoints.py``. Under
``torchrun`` ``distributed`` starts the process group (gloo on CPU, NCCL on GPU).
"""

import dataclasses
import hashlib
import math
import os
import random
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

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
from .models import ModelConfig, build_model
from .precision import cpu_info
from .train_config import LEGACY_DEFAULTS, RESUMABLE_CHANGES, TrainConfig


@dataclasses.dataclass
class TrainResult:
    model: torch.nn.Module  # the trained model (unwrapped from DDP), in train mode
    iteration: int
    best_val_loss: float
    best_iteration: int
    last: Path
    best: Path


def distributed(device) -> tuple[int, int, bool]:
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


def training_device(config: TrainConfig):
    if config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available()):
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device("cpu")


def describe_data(dataset) -> dict:
    """A JSON-friendly description of a dataset for checkpoints: its metadata, with arrays
    as lists and long strings (e.g. the collection config) replaced by a short hash."""
    metadata = {k: "sha256:" + hashlib.sha256(v.encode()).hexdigest()[:16]
                if isinstance(v, str) and len(v) > 200 else v
                for k, v in dict(dataset.metadata).items()}
    return {**plain(metadata, "data"), "pairs": len(dataset)}


def rng_state() -> dict:
    # numpy's key array as a list: an array would need a full unpickle to load.
    kind, keys, position, has_gauss, gauss = np.random.get_state()
    state = {"torch": torch.get_rng_state(),
             "numpy": [kind, keys.tolist(), position, has_gauss, gauss],
             "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(tuple(state["numpy"]))  # a list or (older runs) an array of keys
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class Run:
    """One training run in progress: model, optimiser and scheduler, where it starts, the
    best validation loss so far, and the description its checkpoints carry."""

    def __init__(self, config: TrainConfig, requested: TrainConfig, train_set, out_dir: Path,
                 rank: int, world: int):
        self.config, self.requested, self.out_dir = config, requested, out_dir
        self.rank, self.world, self.lead = rank, world, rank == 0
        self.device = training_device(config)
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
                               "cpu": cpu_info()[0]},
            "resolution": list(train_set.resolution),
            "intrinsics": intrinsics_dict(train_set.intrinsics),
            "data": describe_data(train_set),
            "torch_version": str(torch.__version__),  # not a TorchVersion: plain types only
        }
        # A fine-tuning run (init_from) continues its source's mask-sharpening schedule.
        self.start, self.best_val, self.best_it, self.schedule_offset = 0, math.inf, 0, 0
        self.rng_states = None
        self.last_saved = None
        self.renders = None  # the near-goal renders best.pt is chosen on (rank 0)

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
        check_resumable(checkpoint, self.requested, train_set, self.last_path)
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
        have = {**dataclasses.asdict(ModelConfig()), **source["model_config"]}
        want = dataclasses.asdict(self.config.model)
        grown = {**have, "num_parts": want["num_parts"]} == want \
            and have["num_parts"] < want["num_parts"]
        if have != want and not grown:
            raise CheckpointMismatch(
                f"init_from {path} holds a {source['model_config']} model; this "
                f"run trains {want}: they must be equal (or differ only in more num_parts)")
        if grown:  # an object scene's model from the arm's: the new parts start untrained
            load_grown_parts(self.model, source["model"])
        else:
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


def load_grown_parts(model, state: dict) -> None:
    """Loads a model trained with fewer parts into ``model`` (more ``num_parts``): every
    weight of the same shape as is; a weight with a part axis (mask channels, pose outputs,
    the transition's pose inputs and outputs, parts outer-most in each flattened axis) gets
    the source's leading entries, the new parts' entries keeping their initialisation."""
    own = model.state_dict()
    for name, target in own.items():
        value = state.get(name)
        if value is None or value.dim() != target.dim():
            raise CheckpointMismatch(f"init_from lacks {name} (or it has another rank): it "
                                     "is not this kind of model")
        if value.shape == target.shape:
            target.copy_(value)
            continue
        if any(v > t for v, t in zip(value.shape, target.shape)):
            raise CheckpointMismatch(f"init_from's {name} {tuple(value.shape)} is larger than "
                                     f"this model's {tuple(target.shape)}")
        target[tuple(slice(0, v) for v in value.shape)].copy_(value)
    model.load_state_dict(own)


def save_last(run: Run, done: int) -> None:
    """``last.pt`` with every rank's random states (a collective: every rank takes part)."""
    rng = [None] * run.world
    if run.world > 1:
        dist.all_gather_object(rng, rng_state())
    else:
        rng = [rng_state()]
    if run.lead:
        save_checkpoint(run.last_path, run.checkpoint(done, rng=rng))
    run.last_saved = done


def check_resumable(checkpoint: dict, config: TrainConfig, train_set, path: Path) -> None:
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
