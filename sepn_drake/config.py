"""Configuration of the station, as dataclasses loaded from YAML with ``yaml_load_typed``.

Every setting of the scene (model, arm control, camera, room, sampling of configurations)
lives here and in ``diagrams/*.yaml``; nothing is a command-line flag.
"""


import dataclasses
import math
import os
import re
import types
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load, yaml_load_typed

REPO_ROOT = Path(__file__).resolve().parents[1]
DIAGRAMS_DIR = REPO_ROOT / "diagrams"
MODELS_DIR = REPO_ROOT / "models"
# The user's cache (converted meshes, the servo's precision choices): $SEPN_DRAKE_CACHE or
# ~/.cache/sepn_drake.
CACHE_ENV = "SEPN_DRAKE_CACHE"


def cache_dir() -> Path:
    """The user's sepn_drake cache folder (``CACHE_ENV``, else ~/.cache/sepn_drake)."""
    return Path(os.environ.get(CACHE_ENV, "~/.cache/sepn_drake")).expanduser()


# The right arm's joints, in the order of every per-joint setting (and of every per-joint
# array in the package). The base layer owns them: the settings below are checked against
# them, and sim.baxter_model builds the model that moves them.
RIGHT_ARM_JOINTS = ("right_s0", "right_s1", "right_e0", "right_e1",
                    "right_w0", "right_w1", "right_w2")
NUM_JOINTS = len(RIGHT_ARM_JOINTS)

# Baxter's "tucked" left arm keeps it behind the torso, out of the right arm's images.
DEFAULT_NOMINAL_POSITIONS = {
    "left_s0": -1.0, "left_s1": -2.07, "left_e0": 3.0, "left_e1": 2.55,
    "left_w0": 0.0, "left_w1": 0.01, "left_w2": 0.0,
}


@dataclasses.dataclass
class BaxterModelConfig:
    """How the renderable Baxter model is built (``sepn_drake.sim.baxter_model``)."""

    # Decimate meshes for rendering speed (False keeps every original triangle).
    decimate: bool = True
    # Triangle budget over all visual geometry instances when decimating.
    target_triangles: int = 30000
    # No mesh is cut below this many triangles, so small parts (fingers) stay whole.
    min_triangles_per_mesh: int = 600
    # Positions (rad or m) at which the non-right-arm joints are welded; others at 0.
    nominal_positions: dict[str, float] = dataclasses.field(
        default_factory=lambda: dict(DEFAULT_NOMINAL_POSITIONS))
    # Where built models go; empty means $SEPN_DRAKE_CACHE or ~/.cache/sepn_drake.
    cache_dir: str = ""


@dataclasses.dataclass
class ArmConfig:
    """The plant and the right arm's position control."""

    # Discrete MultibodyPlant step (s).
    time_step: float = 0.004
    # PD gains of the seven right-arm actuators (s0 s1 e0 e1 w0 w1 w2), N m/rad and N m s/rad.
    kp: list[float] = dataclasses.field(
        default_factory=lambda: [800.0, 800.0, 500.0, 500.0, 200.0, 200.0, 100.0])
    kd: list[float] = dataclasses.field(
        default_factory=lambda: [60.0, 60.0, 30.0, 30.0, 10.0, 10.0, 5.0])
    # Period (s) of the velocity-command integrator that makes the position command.
    command_period: float = 0.004
    # Initial right-arm joint positions (rad).
    initial_positions: list[float] = dataclasses.field(
        default_factory=lambda: [0.75, -0.3, 0.0, 1.3, 0.0, 0.5, 0.0])


@dataclasses.dataclass
class CameraConfig:
    """A depth camera with the original simulated camera's intrinsics, scaled.

    The camera renders (and is noisy) at ``sensor_width`` x ``sensor_height``; the model
    reads ``width`` x ``height``, each pixel the area average of a block of sensor pixels
    (``sim.resize``). A sensor size of 0 renders at the model's size, one ray a pixel.
    """

    # The model's input image.
    width: int = 80
    height: int = 60
    # The sensor's image: an integer multiple of the model's (0 = the model's size).
    sensor_width: int = 0
    sensor_height: int = 0
    # Intrinsics of the original 640x480 simulated camera; scaled to width x height.
    reference_width: int = 640
    reference_height: int = 480
    reference_focal: float = 589.366
    reference_center: list[float] = dataclasses.field(default_factory=lambda: [320.5, 240.5])
    # Camera position and the point it looks at, in the world (robot base) frame, metres.
    position: list[float] = dataclasses.field(default_factory=lambda: [0.55, -1.35, 0.15])
    target: list[float] = dataclasses.field(default_factory=lambda: [0.5, -0.26, 0.15])
    # Up direction used to level the camera (world frame).
    up: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 1.0])
    # Depth range (m) of the sensor; outside it depth reads 0 (too close) or inf (too far).
    depth_range: list[float] = dataclasses.field(default_factory=lambda: [0.1, 6.0])
    # Rate (Hz) at which the sensor publishes images.
    fps: float = 30.0


def sensor_size(camera: CameraConfig) -> tuple[int, int]:
    """(width, height) the camera renders at."""
    return (camera.sensor_width or camera.width, camera.sensor_height or camera.height)


@dataclasses.dataclass
class RoomConfig:
    """Floor and walls, so that depth is defined almost everywhere."""

    include: bool = True
    # Floor height (m, world frame; the pedestal stands at about -0.93).
    floor_z: float = -0.93
    # Distance (m) of the back wall behind the arm, along the camera's line of sight.
    back_wall_y: float = 0.9


@dataclasses.dataclass
class SamplingConfig:
    """The distribution of right-arm configurations the data is drawn from.

    Positions are drawn uniformly in ``center +- half_range`` (rad), clipped to the joint
    limits. Narrow ranges around a nominal pose keep every link in the tight view.
    """

    center: list[float] = dataclasses.field(
        default_factory=lambda: [0.75, -0.3, 0.0, 1.3, 0.0, 0.5, 0.0])
    half_range: list[float] = dataclasses.field(
        default_factory=lambda: [0.35, 0.35, 0.5, 0.45, 0.8, 0.6, 1.2])


@dataclasses.dataclass
class MotionConfig:
    """The motions the data is recorded from (``sepn_drake.data.motions``).

    Each trajectory starts at rest in a configuration drawn from ``sampling`` and runs
    motions back to back; every motion keeps the arm inside the sampling box (in view).
    """

    # Fraction of motions that are whole-arm moves to an IK end-effector target; the rest
    # are babbling (random subsets of joints, or a single joint, with velocity ramps).
    whole_arm_fraction: float = 0.5
    # Fraction of babbling motions that drive a single joint.
    single_joint_fraction: float = 0.3
    # How often each joint s0..w2 is picked for babbling (relative weights). The wrist
    # (w0 w1 w2) is under-learned with equal weights: give it more.
    joint_weights: list[float] = dataclasses.field(
        default_factory=lambda: [1.0, 1.0, 1.0, 1.0, 1.5, 1.5, 1.5])
    # Babbling peak speed (rad/s), drawn uniformly, times the joint's speed scale (the
    # original drove joints 3-4 x1.25 and 5-6 x1.5, counting from 0), capped at the
    # joint's velocity limit times ``velocity_limit_fraction``.
    babble_speed: list[float] = dataclasses.field(default_factory=lambda: [0.5, 1.5])
    speed_scale: list[float] = dataclasses.field(
        default_factory=lambda: [1.0, 1.0, 1.0, 1.25, 1.25, 1.5, 1.5])
    # Ramp-up and ramp-down time (s) of a babbling motion, and its duration range (s).
    ramp_time: float = 1.0
    babble_duration: list[float] = dataclasses.field(default_factory=lambda: [2.0, 3.5])
    # Whole-arm moves: peak joint speed (rad/s) of the smooth (minimum-jerk) trajectory,
    # and the shortest duration (s).
    whole_arm_speed: float = 1.0
    whole_arm_min_duration: float = 1.0
    # Every joint speed stays below this fraction of the plant's velocity limit.
    velocity_limit_fraction: float = 0.9
    # An end-effector target must project this many pixels inside the image border.
    target_margin_px: float = 2.0


@dataclasses.dataclass
class RecordingConfig:
    """How recordings are cut into trajectories and HDF5 shards (``sepn_drake.data.recorder``).

    Frames are recorded at ``camera.fps``. A shard holds ``trajectories_per_shard``
    trajectories of ``trajectory_frames`` frames each; shard i's data depends only on
    ``seed`` and i, so any split of the shards across workers gives identical data.
    """

    seed: int = 0
    trajectory_frames: int = 600
    trajectories_per_shard: int = 4
    # gzip level of the image datasets (0-9); chunks hold one frame.
    compression_level: int = 4
    # Also store every frame as the noisy sensor (``noise``'s depth model, at the sensor's
    # resolution, then the resize) reads it: the training-time noise augmentation of a
    # clean recording. Only for a clean station (``noise.enabled: false``).
    noisy_copy: bool = False


@dataclasses.dataclass
class NoiseConfig:
    """The noisy-sensor condition (``sepn_drake.sim.noise``); ``enabled: false`` is a clean sensor.

    Ground truth (link poses, part labels, joint angles) stays exact; the depth, the
    camera pose and the commands that reach the arm are perturbed.
    """

    enabled: bool = False
    # Axial depth noise of a structured-light sensor:
    # sigma_z = depth_sigma_base + depth_sigma_quadratic (z - depth_sigma_offset)^2 (metres);
    # the defaults are the published Kinect fit.
    depth_sigma_base: float = 0.0012
    depth_sigma_quadratic: float = 0.0019
    depth_sigma_offset: float = 0.4
    # Pixels whose 3x3 neighbourhood spans more than ``edge_threshold`` metres of depth are
    # dropped with probability ``edge_dropout``; any pixel with ``random_dropout``.
    edge_threshold: float = 0.03
    edge_dropout: float = 0.5
    random_dropout: float = 0.01
    # Camera-pose jitter drawn once per trajectory: position sigma (m), rotation sigma (rad).
    camera_position_sigma: float = 0.005
    camera_rotation_sigma: float = 0.005
    # Commands reach the arm this many frames late, with Gaussian noise (rad/s) added.
    command_latency_frames: int = 0
    velocity_noise_sigma: float = 0.0


@dataclasses.dataclass
class TableConfig:
    """The table the object rests on: a box welded to the world (world frame, metres)."""

    # Centre of the top (x, y) and its extent along x and y.
    center: list[float] = dataclasses.field(default_factory=lambda: [0.68, -0.3])
    size: list[float] = dataclasses.field(default_factory=lambda: [0.7, 0.6])
    top_z: float = -0.2
    thickness: float = 0.05
    friction: float = 0.4           # Coulomb friction (static = dynamic) of its top


@dataclasses.dataclass
class ObjectConfig:
    """One movable box on a table, a free body in the arm's plant (``docs/station.md``).

    Absent (the default: ``object:`` not in the YAML) the station is the arm alone, exactly
    as before the object existed. The box is placed anew at every trajectory or task: its
    centre uniform in ``region_center +- region_half_range`` (x, y on the table top), its
    yaw uniform in ``yaw_range``; resting on the table.
    """

    size: list[float] = dataclasses.field(default_factory=lambda: [0.08, 0.08, 0.08])
    mass: float = 0.3               # kg
    friction: float = 0.5           # Coulomb friction (static = dynamic) against the arm
    region_center: list[float] = dataclasses.field(default_factory=lambda: [0.68, -0.3])
    region_half_range: list[float] = dataclasses.field(default_factory=lambda: [0.14, 0.1])
    yaw_range: list[float] = dataclasses.field(default_factory=lambda: [-0.6, 0.6])
    # A frame pair counts as the object moving above either (m, rad per frame).
    moved_translation: float = 0.0005
    moved_rotation: float = 0.005
    # Recording: this share of the motions are pushes (sepn_drake.data.motions: an approach
    # above a contact point on a side, down, then a push), the rest today's motions.
    push_fraction: float = 0.85
    push_distance: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.15])
    push_speed: float = 0.1         # m/s of the gripper while pushing
    approach_speed: float = 0.45    # m/s of the gripper on its way to the pre-contact point
    table: TableConfig = dataclasses.field(default_factory=TableConfig)

    def validate(self) -> None:
        """Shapes and signs; placements that need the plant are checked by the station."""
        for name, value, n in (("object.size", self.size, 3),
                               ("object.region_center", self.region_center, 2),
                               ("object.region_half_range", self.region_half_range, 2),
                               ("object.yaw_range", self.yaw_range, 2),
                               ("object.table.center", self.table.center, 2),
                               ("object.table.size", self.table.size, 2)):
            if len(value) != n:
                raise ValueError(f"{name} must have {n} values, got {len(value)}.")
        if min(self.size) <= 0 or self.mass <= 0:
            raise ValueError("object.size and object.mass must be positive.")
        if not 0.0 <= self.push_fraction <= 1.0 or len(self.push_distance) != 2:
            raise ValueError("object.push_fraction must lie in [0, 1] and object.push_distance "
                             "be a [low, high] pair (m).")
        if self.push_speed <= 0 or self.approach_speed <= 0:
            raise ValueError("object.push_speed and object.approach_speed must be positive.")
        if self.friction < 0 or self.table.friction < 0:
            raise ValueError("object.friction and object.table.friction must be >= 0.")
        if min(self.region_half_range) < 0 or self.yaw_range[0] > self.yaw_range[1]:
            raise ValueError("object.region_half_range must be >= 0 and object.yaw_range "
                             "a [low, high] pair.")
        if min(self.table.size) <= 0 or self.table.thickness <= 0:
            raise ValueError("object.table.size and object.table.thickness must be positive.")
        # The box's footprint at any yaw lies within half its diagonal of its centre.
        reach = 0.5 * math.hypot(self.size[0], self.size[1])
        for axis, label in ((0, "x"), (1, "y")):
            lo = self.region_center[axis] - self.region_half_range[axis] - reach
            hi = self.region_center[axis] + self.region_half_range[axis] + reach
            t_lo = self.table.center[axis] - 0.5 * self.table.size[axis]
            t_hi = self.table.center[axis] + 0.5 * self.table.size[axis]
            if lo < t_lo or hi > t_hi:
                raise ValueError(
                    f"object.region_center / object.region_half_range place the box off the "
                    f"table along {label}: its footprint reaches [{lo:.3f}, {hi:.3f}] m, the "
                    f"table top (object.table.center, object.table.size) spans "
                    f"[{t_lo:.3f}, {t_hi:.3f}] m; shrink the region or grow the table.")


def sensor_factor(sensor_width: int, sensor_height: int, width: int, height: int) -> int:
    """The integer block size that maps the sensor's image onto the model's; a ValueError
    naming the keys where there is none."""
    f = sensor_width // width if width else 0
    if f < 1 or sensor_width != f * width or sensor_height != f * height:
        raise ValueError(
            f"the sensor's {sensor_height}x{sensor_width} image is not an integer multiple of "
            f"the model's {height}x{width} (same factor in both directions); set "
            "camera.sensor_width / camera.sensor_height to a multiple of camera.width / "
            "camera.height.")
    return f


@dataclasses.dataclass
class StationConfig:
    """Everything the station builder needs."""

    model: BaxterModelConfig = dataclasses.field(default_factory=BaxterModelConfig)
    arm: ArmConfig = dataclasses.field(default_factory=ArmConfig)
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    room: RoomConfig = dataclasses.field(default_factory=RoomConfig)
    sampling: SamplingConfig = dataclasses.field(default_factory=SamplingConfig)
    motions: MotionConfig = dataclasses.field(default_factory=MotionConfig)
    recording: RecordingConfig = dataclasses.field(default_factory=RecordingConfig)
    noise: NoiseConfig = dataclasses.field(default_factory=NoiseConfig)
    # A movable box on a table (None: the arm alone; dumped YAML then has no object key).
    object: ObjectConfig | None = None

    def validate(self) -> None:
        if self.object is not None:
            self.object.validate()
        n_q = NUM_JOINTS
        for name, value, n in (("arm.kp", self.arm.kp, n_q), ("arm.kd", self.arm.kd, n_q),
                               ("arm.initial_positions", self.arm.initial_positions, n_q),
                               ("sampling.center", self.sampling.center, n_q),
                               ("sampling.half_range", self.sampling.half_range, n_q),
                               ("camera.position", self.camera.position, 3),
                               ("camera.target", self.camera.target, 3),
                               ("camera.depth_range", self.camera.depth_range, 2)):
            if len(value) != n:
                raise ValueError(f"{name} must have {n} values, got {len(value)}.")
        for name, value, n in (("motions.joint_weights", self.motions.joint_weights, n_q),
                               ("motions.speed_scale", self.motions.speed_scale, n_q),
                               ("motions.babble_speed", self.motions.babble_speed, 2),
                               ("motions.babble_duration", self.motions.babble_duration, 2)):
            if len(value) != n:
                raise ValueError(f"{name} must have {n} values, got {len(value)}.")
        if not 0.0 <= self.motions.whole_arm_fraction <= 1.0:
            raise ValueError("motions.whole_arm_fraction must lie in [0, 1].")
        if min(self.motions.joint_weights) < 0 or sum(self.motions.joint_weights) <= 0:
            raise ValueError("motions.joint_weights must be >= 0 with a positive sum.")
        if self.recording.trajectory_frames < 2 or self.recording.trajectories_per_shard < 1:
            raise ValueError("recording.trajectory_frames must be >= 2 and "
                             "recording.trajectories_per_shard >= 1.")
        if self.recording.noisy_copy and self.noise.enabled:
            raise ValueError("recording.noisy_copy stores a clean recording's noisy copy; "
                             "with noise.enabled the recording is already noisy: set one "
                             "of them false.")
        if self.noise.command_latency_frames < 0:
            raise ValueError("noise.command_latency_frames must be >= 0.")
        if self.camera.width <= 0 or self.camera.height <= 0:
            raise ValueError("camera.width and camera.height must be positive.")
        # A sensor size of 0 is the model's (factor 1, one ray a pixel).
        sensor_factor(*sensor_size(self.camera), self.camera.width, self.camera.height)
        if self.arm.time_step <= 0 or self.arm.command_period <= 0:
            raise ValueError("arm.time_step and arm.command_period must be positive.")


class ConfigError(ValueError):
    """A YAML config could not be loaded; the message names the file and the key."""


def load_yaml(path: str | Path, schema):
    """Loads ``path`` into the dataclass ``schema``; unknown keys are errors.

    A file may build on another with a top-level ``base: other.yaml`` (relative to the
    file's folder): it then holds only what it changes, every other value coming from its
    base, which may have a base of its own, to any depth. Without ``base:`` the values
    not in the file are the dataclass's defaults. A missing base file or a cycle is a
    ``ConfigError`` naming both files.

    Every value is checked first (``check_document``), so that a wrong type, NaN or
    infinity is a ``ConfigError`` naming the file and the dotted key."""
    return _load_chain(Path(path), schema, ())


def _load_chain(path: Path, schema, chain: tuple):
    """``load_yaml`` of ``path``, reached through the files ``chain`` (resolved paths)."""
    if not path.is_file():
        raise ConfigError(f"Config file {path} does not exist.")
    try:
        document = yaml_load(filename=str(path))
    except yaml.YAMLError as e:
        raise ConfigError(f"Config file {path} is not valid YAML: {e}") from e
    text = path.read_text()
    defaults = None
    if isinstance(document, dict) and "base" in document:
        base = _base_path(path, document.pop("base"))
        chain = (*chain, path.resolve())
        if base.resolve() in chain:
            cycle = " -> ".join(str(p) for p in (*chain, base.resolve()))
            raise ConfigError(f"Config file {path}: base: {base} makes a cycle ({cycle}); "
                              "a file cannot build on itself.")
        if not base.is_file():
            raise ConfigError(f"Config file {path}: its base: {base} does not exist (base: "
                              f"is relative to {path.parent}).")
        defaults = _load_chain(base, schema, chain)
        if not document:  # nothing changed: the base itself
            return defaults
        text = _BASE_LINE.sub("", text)
        if yaml_load(data=text) != document:  # drake reads the text: it must lack base alone
            raise ConfigError(f"Config file {path}: write base: on one line of its own, at the "
                              "top level (base: other.yaml).")
    check_document(document, schema, path)
    try:
        return yaml_load_typed(schema=schema, data=text, defaults=defaults)
    except (RuntimeError, TypeError, ValueError) as e:
        raise ConfigError(f"Config file {path} does not match {schema.__name__}: {e}. "
                          "Check the key's spelling against the dataclass in "
                          f"{schema.__module__}.") from e


_BASE_LINE = re.compile(r"^base:.*$", re.M)


def _base_path(path: Path, base) -> Path:
    """The file a config's ``base:`` names, relative to the config's folder."""
    if not isinstance(base, str) or not base:
        raise ConfigError(f"Config file {path}: base must be a file name (base: other.yaml), "
                          f"got {base!r}.")
    return path.parent / base


_TYPE_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def check_document(node, schema, path, key: str = "") -> None:
    """Raises ``ConfigError`` for the first value in the YAML ``node`` (as ``yaml_load``
    parses it) that ``schema`` cannot hold, naming ``path`` and the dotted key.

    It converts scalars as ``yaml_load_typed`` does, but that names neither the file nor
    the whole key (``width: "eighty"`` gives only "invalid literal for int()"), and it
    accepts NaN and infinity, which reach Drake or the optimiser as an obscure failure."""
    where = f"Config file {path}: {key or 'the document'}"
    if dataclasses.is_dataclass(schema):
        if not isinstance(node, dict):
            raise ConfigError(f"{where} must be a mapping of {schema.__name__} settings, got "
                              f"{node!r}.")
        hints = typing.get_type_hints(schema)
        for name, value in node.items():
            dotted = f"{key}.{name}" if key else str(name)
            if name not in hints:
                raise ConfigError(f"Config file {path}: {dotted} is not a setting of "
                                  f"{schema.__name__} (it has {', '.join(hints)}); check "
                                  f"its spelling against {schema.__module__}.")
            check_document(value, hints[name], path, dotted)
        return
    origin, args = typing.get_origin(schema), typing.get_args(schema)
    if origin in (typing.Union, types.UnionType):  # Optional[X]: None or an X
        if node is not None:
            check_document(node, next(a for a in args if a is not type(None)), path, key)
        return
    if origin is list:
        if not isinstance(node, list):
            raise ConfigError(f"{where} must be a list, got {node!r}.")
        for i, item in enumerate(node):
            label = f"{key}[{i}]"
            if isinstance(item, dict) and isinstance(item.get("name"), str):
                label += f" ({item['name']})"  # tasks are known by name
            check_document(item, args[0], path, label)
        return
    if origin is dict:
        if not isinstance(node, dict):
            raise ConfigError(f"{where} must be a mapping, got {node!r}.")
        for name, value in node.items():
            check_document(value, args[1], path, f"{key}.{name}")
        return
    if schema not in _TYPE_NAMES:
        return  # no other types in this package's configs
    value = _convert_scalar(node, schema)
    if value is None:
        raise ConfigError(f"{where} must be {_TYPE_NAMES[schema]}, got {node!r}"
                          f"{' (a string)' if isinstance(node, str) else ''}.")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{where} is {node!r}: every number in a config must be finite.")


def _convert_scalar(node, schema):
    """``node`` as ``schema`` by ``yaml_load_typed``'s rules, or None where it refuses."""
    if type(node) is schema:
        return node
    if schema is float and type(node) is int:
        return float(node)
    if schema is int and type(node) is float:
        return int(node) if node.is_integer() else None
    if schema in (int, float) and type(node) is str:
        try:
            return schema(node)
        except ValueError:
            return None
    if schema is bool and node in ("true", "false"):
        return node == "true"
    return None


# The clean station at the CPU default; every other station config builds on it (base:).
BASE_STATION_CONFIG = DIAGRAMS_DIR / "sim.yaml"


def load_station_config(path: str | Path = BASE_STATION_CONFIG) -> StationConfig:
    config = load_yaml(path, StationConfig)
    try:
        config.validate()
        for check in STATION_CHECKS:
            check(config)
    except ValueError as e:  # a value that loads but cannot build a station
        raise ConfigError(f"Config file {path}: {e}") from e
    return config


# Checks of a loaded station config that need a later stage (the object's placements need
# the plant: sim.object_scene adds its check when imported, and make_station runs it too).
STATION_CHECKS: list = []


def station_config_from_yaml(text: str) -> StationConfig:
    """The station config a recording holds (a shard's ``config_yaml``)."""
    config = yaml_load_typed(schema=StationConfig, data=text, defaults=StationConfig())
    config.validate()
    return config


def dump_yaml(config) -> str:
    return yaml_dump_typed(config)
