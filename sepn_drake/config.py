"""Configuration of the station, as dataclasses loaded from YAML with ``yaml_load_typed``.

Every setting of the scene (model, arm control, camera, room, sampling of configurations)
lives here and in ``diagrams/*.yaml``; nothing is a command-line flag.
"""


import dataclasses
from pathlib import Path

from .baxter_model import BaxterModelConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
DIAGRAMS_DIR = REPO_ROOT / "diagrams"
MODELS_DIR = REPO_ROOT / "models"


@dataclasses.dataclass
class ArmConfig:
    """The plant and the right arm's position control."""

    # Discrete MultibodyPlant step (s).
    time_step: float = 0.002
    # PD gains of the seven right-arm actuators (s0 s1 e0 e1 w0 w1 w2), N m/rad and N m s/rad.
    kp: list[float] = dataclasses.field(
        default_factory=lambda: [800.0, 800.0, 500.0, 500.0, 200.0, 200.0, 100.0])
    kd: list[float] = dataclasses.field(
        default_factory=lambda: [60.0, 60.0, 30.0, 30.0, 10.0, 10.0, 5.0])
    # Period (s) of the velocity-command integrator that makes the position command.
    command_period: float = 0.002
    # Initial right-arm joint positions (rad).
    initial_positions: list[float] = dataclasses.field(
        default_factory=lambda: [0.75, -0.3, 0.0, 1.3, 0.0, 0.5, 0.0])


@dataclasses.dataclass
class CameraConfig:
    """A depth camera with the original simulated camera's intrinsics, scaled."""

    width: int = 80
    height: int = 60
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
class StationConfig:
    """Everything the station builder needs."""

    model: BaxterModelConfig = dataclasses.field(default_factory=BaxterModelConfig)
    arm: ArmConfig = dataclasses.field(default_factory=ArmConfig)
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    room: RoomConfig = dataclasses.field(default_factory=RoomConfig)
    sampling: SamplingConfig = dataclasses.field(default_factory=SamplingConfig)

    def validate(self) -> None:
        for name, value, n in (("arm.kp", self.arm.kp, 7), ("arm.kd", self.arm.kd, 7),
                               ("arm.initial_positions", self.arm.initial_positions, 7),
                               ("sampling.center", self.sampling.center, 7),
                               ("sampling.half_range", self.sampling.half_range, 7),
                               ("camera.position", self.camera.position, 3),
                               ("camera.target", self.camera.target, 3),
                               ("camera.depth_range", self.camera.depth_range, 2)):
            if len(value) != n:
                raise ValueError(f"{name} must have {n} values, got {len(value)}.")
        if self.camera.width <= 0 or self.camera.height <= 0:
            raise ValueError("camera.width and camera.height must be positive.")
        if self.arm.time_step <= 0 or self.arm.command_period <= 0:
            raise ValueError("arm.time_step and arm.command_period must be positive.")


class ConfigError(ValueError):
    """A YAML config could not be loaded; the message names the file and the key."""


def load_yaml(path: str | Path, schema):
    """Loads ``path`` into the dataclass ``schema``; unknown keys are errors."""
    from pydrake.common.yaml import yaml_load_typed

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"Config file {path} does not exist.")
    try:
        return yaml_load_typed(schema=schema, filename=str(path))
    except RuntimeError as e:
        raise ConfigError(f"Config file {path} does not match {schema.__name__}: {e}. "
                          "Check the key's spelling against the dataclass in "
                          f"{schema.__module__}.") from e


def load_station_config(path: str | Path = DIAGRAMS_DIR / "sim.yaml") -> StationConfig:
    config = load_yaml(path, StationConfig)
    config.validate()
    return config


def dump_yaml(config) -> str:
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(config)
