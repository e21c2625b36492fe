"""The training configuration: ``TrainConfig``, its checks, and ``load_train_config``.

A training YAML holds only what it changes from the file it names with ``base:`` (relative
to it, chained to any depth: ``config.load_yaml``); ``configs/train_cpu.yaml`` is the CPU
default that the shipped configs build on. A run's ``config.yaml`` and a checkpoint's
``*.train_config.yaml`` are full dumps (no ``base:``).
"""

import dataclasses

from ..config import NoiseConfig, load_yaml
from .models import ModelConfig
from .precision import check_precision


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
    # baselines' weakly driven control paths: studies/table1).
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
        check_precision(self.precision)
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
