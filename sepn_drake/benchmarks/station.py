"""Station benchmarks: rendering alone, and a full station frame with ground truth."""

import time

import numpy as np
from pydrake.systems.analysis import Simulator

from ..config import load_station_config
from ..data.sampling import sample_configurations
from ..experiments.closed_loop import make_servo_station
from ..sim.ground_truth import visibility_mask
from ..sim.resize import flow_from_part_moments
from ..sim.station import camera_geometry, joint_limits, make_station, set_arm_positions


def _config(config_path, height, width, sensor=None):
    """The config at model resolution height x width, rendered at ``sensor`` (H, W) (None:
    one ray a model pixel)."""
    config = load_station_config(config_path)
    config.camera.height, config.camera.width = height, width
    config.camera.sensor_height, config.camera.sensor_width = sensor or (0, 0)
    return config


def render_fps(config_path, height: int, width: int, frames: int = 100, seed: int = 0,
               sensor=None) -> float:
    """Renders per second at random configurations (no dynamics): the sensor's depth and
    labels, and with a ``sensor`` resolution (H, W) also the resize to the model's
    height x width images (points, majority parts, part moments)."""
    names = ["sensor.depth_image", "sensor.label_image"]
    if sensor is not None:
        names += ["camera.point_cloud_image", "camera.part_moments"]
    return _ports_fps(_config(config_path, height, width, sensor), names, frames, seed)


def _ports_fps(config, names, frames: int, seed: int, build=make_station) -> float:
    """Frames per second of evaluating the ports ``names`` of the station ``build`` makes
    (``make_station``, or the servo's) at random configurations (no dynamics), 5 warm-up
    frames left out."""
    station = build(config)
    context = station.CreateDefaultContext()
    lower, upper = joint_limits(station)
    qs = sample_configurations(config.sampling, lower, upper, frames + 5,
                               np.random.default_rng(seed))
    ports = [station.GetOutputPort(n) for n in names]
    for i, q in enumerate(qs):
        if i == 5:
            start = time.perf_counter()
        set_arm_positions(station, context, q)
        for port in ports:
            port.Eval(context)
    return frames / (time.perf_counter() - start)


def station_fps(config_path, height: int, width: int, frames: int = 100,
                sensor=None) -> float:
    """Frames per second of the whole station at the camera rate: simulate 1/30 s under a
    velocity command, render depth + labels (at ``sensor`` (H, W) and resized, where
    given), read XYZ, parts and link poses, and compute flow and visibility against the
    previous frame."""
    config = _config(config_path, height, width, sensor)
    station = make_station(config)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    set_arm_positions(station, context, config.arm.initial_positions)
    command = station.GetInputPort("baxter.velocity_command")
    K = camera_geometry(station).model
    dt = 1.0 / config.camera.fps
    ports = [station.GetOutputPort(n) for n in ("camera.point_cloud_image", "camera.part_image",
                                                "baxter.link_poses_in_camera",
                                                "camera.part_moments")]
    previous = None
    for i in range(frames + 5):
        if i == 5:
            start = time.perf_counter()
        t = context.get_time()
        command.FixValue(context, 0.5 * np.sin(np.arange(1, 8) * 0.7 * t + np.arange(7)))
        simulator.AdvanceTo(t + dt)
        current = [p.Eval(context).copy() for p in ports]
        if previous is not None:
            flow = flow_from_part_moments(previous[3], previous[2], current[2])
            visibility_mask(previous[0], previous[1], flow, current[0], current[1], K)
        previous = current
    return frames / (time.perf_counter() - start)


def servo_camera_fps(config_path, height: int, width: int, frames: int = 100,
                     sensor=(240, 320), bare: bool = False, seed: int = 0) -> float:
    """Frames per second of what a pose servo reads at random configurations: the sensor's
    depth render resized to the model's point cloud (no label image, no ground truth), on
    the servo's station (hidden bodies left out of the renders); ``bare``: the depth render
    alone, the bound it is measured against."""
    name = "sensor.depth_image" if bare else "camera.point_cloud_image"
    return _ports_fps(_config(config_path, height, width, sensor), [name], frames, seed,
                      build=make_servo_station)


def servo_resize_ms(config_path, height: int, width: int, sensor=(240, 320),
                    repeats: int = 200) -> float:
    """Milliseconds of the servo's resize alone (a rendered sensor depth image -> the
    model's point cloud: the station's ``AreaResize.points``), the median of ``repeats``."""
    config = _config(config_path, height, width, sensor)
    station = make_station(config)
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, config.arm.initial_positions)
    depth = station.GetOutputPort("sensor.depth_image").Eval(context).data[:, :, 0].copy()
    resize = station.GetSubsystemByName("resize")
    times = []
    for _ in range(repeats + 5):
        start = time.perf_counter()
        resize.points(depth)
        times.append(time.perf_counter() - start)
    return float(np.median(times[5:]) * 1e3)
