"""The servo's settings: ``ServoConfig``, Drake-style dataclasses that load from YAML
(``yaml_load_typed(schema=ServoConfig, ...)``), with a sub-config per job:

- ``stop``: the stop rules (``StopConfig``);
- ``monitor``: the model monitor (``monitor.MonitorConfig``);
- ``runtime``: where and in what precision a learned model runs (``RuntimeConfig``);
- ``mpc``: PoseMPC's planner (``MPCConfig``; the planners: ``mpc``);
- ``goal_relative``: the goal-relative estimator near the goal (``GoalRelativeConfig``);
- ``own_moves``: the finisher that reads the last degrees from the servo's own small moves,
  and its far-stall recovery (``own_moves.OwnMovesConfig``);

and the step's own constants at the top. Overrides (a sweep's ``--servo KEY=VALUE``) name
a setting by its dotted key, ``monitor.window`` or ``u_max`` (``setting_keys``,
``apply_overrides``); the flat keys of the config before it was nested (``mpc_horizon``,
``monitor_window``, ...) are read from old sweep folders (``LEGACY_KEYS``) and refused on
the command line with their new name; a retired setting's key (``RETIRED_KEYS``) is refused
with the issue that retired it.
"""

import copy
import dataclasses

import numpy as np

from ..config import NUM_JOINTS, ConfigError
from ..learning.precision import check_precision
from .monitor import MonitorConfig
from .own_moves import OwnMovesConfig
from .runtimes import RUNTIMES

# Algorithm 1's two steps, Gauss-Newton and the gradient of the error, and the
# receding-horizon planner over the transition (PoseMPC, sepn_drake.control.mpc).
METHODS = ("gn", "backprop", "mpc")


@dataclasses.dataclass
class StopConfig:
    """When the servo stops: the error below ``below`` x the initial error (converged),
    after ``max_steps``, or when the error rose ``max_rises`` times in a row. 1e-5 helps
    the noise-trained depth-only models on a 33-task development set but doubles the clean
    iterations and never fires under sensor noise (studies/depth_only_ablation). An
    initial error below ``min_initial_error`` means the model cannot tell start and goal
    apart (a collapsed pose space): the servo fails instead of "converging" at step 0."""

    below: float = 1e-4
    max_steps: int = 200
    max_rises: int = 10
    min_initial_error: float = 1e-9


@dataclasses.dataclass
class RuntimeConfig:
    """How a learned model runs in the closed loop."""

    # Torch's threads (and NumPy's BLAS's, runtimes.compute_threads): fixed, so that a
    # task's result does not depend on how many cores or workers ran it.
    threads: int = 1
    # Learned models' convolutions: "auto" (of fp32 and bf16 + channels-last, the one
    # measured faster on this CPU for the net and its input size, fp32 without timing where
    # the CPU has no bf16 units: control/precision_choice.py), "fp32" or "bf16".
    precision: str = "auto"
    # SE3-Pose-Nets' pose path (the per-frame encoder call) on "eager" PyTorch, or on
    # "openvino", "onnxruntime" (fp32 only), "openvino_int8" (fp32 only; int8
    # convolutions, needs calibration_data) or "compile" (torch.compile): the runtimes of
    # sepn_drake.control.runtimes (pip install -e ".[fast]" for all but compile).
    name: str = "eager"
    # Recorded shards (a scripts/collect_data.py directory) at the model's resolution,
    # whose "val" point clouds calibrate the int8 ranges of "openvino_int8"; read only
    # for that runtime.
    calibration_data: str = ""

    def validate(self) -> None:
        check_precision(self.precision, "servo runtime.precision")
        if self.name not in RUNTIMES:
            raise ValueError(f"servo runtime.name {self.name!r} is not one of {RUNTIMES}.")
        if self.name == "openvino_int8" and not self.calibration_data:
            raise ValueError("servo runtime 'openvino_int8' needs calibration point clouds: "
                             "set runtime.calibration_data to a directory of recorded "
                             "shards at the model's resolution (--servo "
                             "runtime.name=openvino_int8 runtime.precision=fp32 "
                             "runtime.calibration_data=data/sim).")
        if self.threads < 1:
            raise ValueError(f"servo runtime.threads ({self.threads}) must be >= 1.")


@dataclasses.dataclass
class GoalRelativeConfig:
    """The goal-relative estimator (``learning.goal_relative``; ``servo_models.
    GoalRelativeGoal``): a checkpoint reads the current and the goal depth together, and
    near the goal the servo steers to the current poses moved by its estimated difference
    instead of the goal image's own poses. '' is off (the goal image's poses throughout).
    The estimate counts fully while its joint offsets are all within ``near_deg``, not at
    all beyond ``far_deg``, and blends in between."""

    checkpoint: str = ""
    near_deg: float = 2.0
    far_deg: float = 4.0
    # The links s0.. (1-6) that take the estimate; the others (and w2's link, unless 6)
    # keep the goal image's poses: where the estimator does not resolve a joint near the
    # goal, its links steer by the encoder as before. 4 (s0..e1): the shipped estimator
    # resolves s0-e1 to 0.07-0.21 degrees at the development goals but not w0 (its offset's
    # RMS 0.62, no better than no estimate); on the development sets 6 servoed 8 of 44, 4
    # 29.5, none 28.5 (studies/goal_relative).
    links: int = 4

    def validate(self) -> None:
        if not 1 <= self.links <= 6:
            raise ValueError(f"servo goal_relative.links ({self.links}) must be 1-6 (s0..w1).")
        if not 0.0 <= self.near_deg < self.far_deg:
            raise ValueError(f"servo goal_relative.near_deg ({self.near_deg}) must be >= 0 and "
                             f"below goal_relative.far_deg ({self.far_deg}).")


@dataclasses.dataclass
class MPCConfig:
    """PoseMPC (method "mpc"): every period it plans ``horizon`` controls, each held
    ``step`` periods (move blocking: horizon x step periods ahead in ``horizon``
    transition calls per rollout), over the transition with ``planner`` "mppi"
    (sampling) or "ilqr", ``iterations`` planner iterations (warm-started from last
    period's plan), and commands the plan's first control."""

    planner: str = "mppi"
    horizon: int = 8
    step: int = 3
    iterations: int = 2
    # MPPI: ``samples`` rollouts per iteration, with noise of std noise x u_max (x the
    # Gauss-Newton speed where that is less: near the goal) and temperature
    # temperature x (median - best rollout cost); ``seed`` seeds each period's noise.
    samples: int = 64
    noise: float = 0.5
    temperature: float = 0.1
    seed: int = 0
    # The plan's cost: the pose error at each planned step over the current one (weight 1,
    # the last step 1 + terminal), plus smoothness x ||u_t - u_{t-1}||^2 / u_max^2.
    terminal: float = 1.0
    # The pose error measured "joint": through Gauss-Newton's metric (each joint's error
    # counts alike), "pose": the plain mean square of the residual, or "auto": pose until
    # the error is below decay_below x the initial error, joint from there (the metric is
    # a linearisation: far from the goal it misled the wrist roll the wrong way round).
    cost: str = "auto"
    smoothness: float = 0.05
    # "joint": every joint's speed within u_max (the joints' velocity limit); "norm": the
    # command's norm within u_max, as Gauss-Newton's.
    velocity_limit: str = "joint"
    # Smooth controls: no joint's command changes by more than max_accel / rate_hz from
    # one period to the next (rad/s^2; 10: full speed from rest in 3 periods).
    max_accel: float = 10.0
    # A pose's origin within keepout_margin of a keep-out box (ServoConfig.keepout_boxes)
    # costs keepout_weight x (depth / margin)^2.
    keepout_margin: float = 0.03
    keepout_weight: float = 1000.0

    def validate(self) -> None:
        """Checked for every method: a sweep's overrides are shared."""
        if self.planner not in ("mppi", "ilqr"):
            raise ValueError(f"servo mpc.planner {self.planner!r} is not 'mppi' or 'ilqr'.")
        if self.cost not in ("joint", "pose", "auto"):
            raise ValueError(f"servo mpc.cost {self.cost!r} is not 'joint', 'pose' or "
                             "'auto'.")
        if self.velocity_limit not in ("joint", "norm"):
            raise ValueError(f"servo mpc.velocity_limit {self.velocity_limit!r} is not "
                             "'joint' or 'norm'.")
        for name in ("horizon", "step", "iterations", "samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"servo mpc.{name} ({getattr(self, name)}) must be >= 1.")
        if self.planner == "mppi" and self.samples < 4:
            raise ValueError(f"servo mpc.samples ({self.samples}) must be >= 4: MPPI keeps "
                             "three of its rollouts for the last plan, Gauss-Newton and "
                             "standing still.")
        for name in ("noise", "temperature", "max_accel", "keepout_margin"):
            if not getattr(self, name) > 0:
                raise ValueError(f"servo mpc.{name} ({getattr(self, name)}) must be > 0.")
        for name in ("terminal", "smoothness", "keepout_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"servo mpc.{name} ({getattr(self, name)}) must be >= 0.")


@dataclasses.dataclass
class ServoConfig:
    """Constants of the controller (the original's, with thresholds made relative)."""

    # "gn" (Gauss-Newton), "backprop" (gradient of the error) or "mpc": METHODS.
    method: str = "gn"
    # Maximum joint speed (rad/s); the command is u_max * step / ||step||.
    u_max: float = 1.0
    # Control rate (Hz); the model predicts one period ahead.
    rate_hz: float = 30.0
    # Finite-difference step on the controls and Gauss-Newton damping (lambda).
    fd_eps: float = 1e-3
    damping: float = 1e-4
    # The step size decays by this factor each step once the error is below
    # decay_below x the initial error (the original: 0.975 once its error fell below 1).
    decay: float = 0.975
    decay_below: float = 0.05
    # Joints the servo moves (0-based, s0..w2); the others get zero velocity.
    controlled_joints: list[int] = dataclasses.field(default_factory=lambda: [0, 1, 2, 3, 4, 5])
    # Error = error_scale x 0.5 x mean squared residual (the original's x1000).
    error_scale: float = 1000.0
    # A sensitivity probe, off (0) by default: Gaussian noise of this std (m, and unitless
    # for the rotation entries) added to every pose a learned encoder returns, seeded by
    # pose_jitter_seed and the frame itself (servo_models.JitteredPoses). Sweeps with a
    # few seeds at ~1e-6 (fp32 rounding) tell a servo outcome that holds from one that
    # turns on the encoder's last bits (studies/jitter_rule).
    pose_jitter: float = 0.0
    pose_jitter_seed: int = 0
    # Keep-out boxes in the camera frame, [x_min, y_min, z_min, x_max, y_max, z_max] (m),
    # that no link's true origin may enter: every method's run counts the steps one was
    # inside as violations (closed_loop.run_task, which adds the task's own boxes), and
    # PoseMPC's cost keeps its poses' origins out (mpc.keepout_margin, keepout_weight).
    keepout_boxes: list[list[float]] = dataclasses.field(default_factory=list)
    stop: StopConfig = dataclasses.field(default_factory=StopConfig)
    monitor: MonitorConfig = dataclasses.field(default_factory=MonitorConfig)
    runtime: RuntimeConfig = dataclasses.field(default_factory=RuntimeConfig)
    mpc: MPCConfig = dataclasses.field(default_factory=MPCConfig)
    goal_relative: GoalRelativeConfig = dataclasses.field(default_factory=GoalRelativeConfig)
    own_moves: OwnMovesConfig = dataclasses.field(default_factory=OwnMovesConfig)

    def validate(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"servo method {self.method!r} is not one of {METHODS}.")
        if not self.pose_jitter >= 0.0:
            raise ValueError(f"servo pose_jitter ({self.pose_jitter}) must be >= 0.")
        self.runtime.validate()
        self.monitor.validate()
        self.mpc.validate()  # for every method: a sweep's overrides are shared
        self.goal_relative.validate()
        self.own_moves.validate()
        for i, box in enumerate(self.keepout_boxes):
            if len(box) != 6 or not np.all(np.isfinite(box)) or \
                    not np.all(np.less(box[:3], box[3:])):
                raise ValueError(f"servo keepout_boxes[{i}] = {box} must be [x_min, y_min, "
                                 "z_min, x_max, y_max, z_max] in the camera frame (m), each "
                                 "min below its max.")
        bad = [j for j in self.controlled_joints if not 0 <= j < NUM_JOINTS]
        if bad or not self.controlled_joints:
            raise ValueError(f"controlled_joints {self.controlled_joints} must be a non-empty "
                             f"subset of 0..{NUM_JOINTS - 1}.")


def setting_keys(schema=ServoConfig, prefix: str = "") -> list[str]:
    """Every setting's dotted key: "method", ..., "stop.below", ..., "mpc.horizon"."""
    keys = []
    for field in dataclasses.fields(schema):
        if isinstance(field.default_factory, type) and \
                dataclasses.is_dataclass(field.default_factory):
            keys += setting_keys(field.default_factory, f"{prefix}{field.name}.")
        else:
            keys.append(prefix + field.name)
    return keys


# The flat ServoConfig's keys that moved into a sub-config (the others kept their name):
# an old sweep folder's servo_overrides.json is read with them.
LEGACY_KEYS = {
    **{f"mpc_{k}": f"mpc.{k}" for k in (
        "planner", "horizon", "step", "iterations", "samples", "noise", "temperature",
        "seed", "terminal", "cost", "smoothness", "velocity_limit", "max_accel")},
    "keepout_margin": "mpc.keepout_margin", "keepout_weight": "mpc.keepout_weight",
    "stop_below": "stop.below", "max_steps": "stop.max_steps",
    "max_rises": "stop.max_rises", "min_initial_error": "stop.min_initial_error",
    "monitor_window": "monitor.window", "monitor_min_skill": "monitor.min_skill",
    "monitor_min_motion": "monitor.min_motion", "monitor_above": "monitor.above",
    "threads": "runtime.threads", "precision": "runtime.precision",
    "runtime": "runtime.name", "calibration_data": "runtime.calibration_data",
}


# Settings that were retired, with why: refused by name rather than as unknown keys.
_METRIC_RETIRED = (
    "the state-dependent metric was retired in issue 39 (it servoed fewer development tasks "
    "than the plain residual and no result used it: studies/servo_metric/README.md); the "
    "servo always uses the plain pose residual now: drop the setting")
RETIRED_KEYS = {"metric.bank": _METRIC_RETIRED, "metric.neighbours": _METRIC_RETIRED}


def check_keys(keys, where: str = "--servo") -> None:
    """Raises a ConfigError naming the valid keys (a renamed key's new name, a retired
    key's issue) for any of ``keys`` that is not a setting."""
    valid = setting_keys()
    for key in keys:
        if key in valid:
            continue
        if key in LEGACY_KEYS:
            raise ConfigError(f"{where} {key}: the servo setting is now {LEGACY_KEYS[key]} "
                              f"(ServoConfig is nested); pass {LEGACY_KEYS[key]}=VALUE.")
        if key in RETIRED_KEYS:
            raise ConfigError(f"{where} {key}: {RETIRED_KEYS[key]}.")
        raise ConfigError(f"{where} {key}: not a servo setting; the settings are "
                          f"{', '.join(valid)}.")


def canonical_overrides(overrides: dict) -> dict:
    """Overrides with the flat config's keys renamed to their dotted keys (an old sweep
    folder's), the others as they are."""
    return {LEGACY_KEYS.get(k, k): v for k, v in (overrides or {}).items()}


def nested(overrides: dict) -> dict:
    """{"monitor.window": 0} -> {"monitor": {"window": 0}}: a YAML document's shape."""
    document = {}
    for key, value in overrides.items():
        *path, name = key.split(".")
        node = document
        for part in path:
            node = node.setdefault(part, {})
        node[name] = value
    return document


def setting(config, key: str):
    """The value of the dotted-key setting ``key`` ("monitor.window") of a config."""
    for part in key.split("."):
        config = getattr(config, part)
    return config


def apply_overrides(config: ServoConfig, overrides: dict | None) -> ServoConfig:
    """A copy of ``config`` with the dotted-key ``overrides`` set (unknown keys refused by
    name, ``check_keys``); the sub-configs are copies too."""
    overrides = overrides or {}
    check_keys(overrides, "servo override")
    config = copy.deepcopy(config)
    for key, value in overrides.items():
        parent, _, name = key.rpartition(".")
        setattr(setting(config, parent) if parent else config, name, value)
    return config

