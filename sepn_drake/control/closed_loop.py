"""Closed-loop servo runs: the station and a servo composed in one Diagram, one task."""

import contextlib
import dataclasses
import time
import zlib
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from ..sim.station import jitter_camera, make_station, set_arm_positions
from .controller import PoseSpaceServo, ServoConfig
from .servo_models import OraclePoseModel
from .tasks import ServoTask, check_task

SUCCESS_DEG = 1.5  # every controlled joint within this of the goal (the original's rule)


def _checkpoint_file(model_name: str) -> Path:
    path = Path(model_name)
    if not path.is_file():
        raise FileNotFoundError(f"servo model {model_name!r} is neither 'oracle' nor an "
                                "existing checkpoint file (.pt).")
    return path


def uses_joint_angles(model_name: str) -> bool:
    """Whether 'oracle' or the checkpoint file ``model_name`` sees the joint angles (what
    the checkpoint says, not its file name)."""
    if model_name == "oracle":
        return True
    from ..learning.training import load_checkpoint

    return load_checkpoint(_checkpoint_file(model_name))["model_config"]["kind"].endswith("_ja")


def servo_config_for(model_name: str, method: str, **overrides) -> ServoConfig:
    """Top six joints for models without joint angles, all seven with (and the oracle)."""
    joints = list(range(7)) if uses_joint_angles(model_name) else list(range(6))
    return dataclasses.replace(ServoConfig(method=method, controlled_joints=joints),
                               **overrides)


def make_servo_model(model_name: str, station, station_config, dt: float,
                     precision: str = "auto", runtime: str = "eager",
                     calibration_data: str = ""):
    """'oracle', or a checkpoint file: SE3-Pose-Nets servo in pose space, SE3-Nets and flow
    nets in point space. A checkpoint trained for another resolution or camera is refused.
    ``precision``: the learned model's convolutions ("auto", "fp32" or "bf16");
    ``runtime``: an SE3-Pose-Net's pose-path runtime (``ServoConfig.runtime``);
    ``calibration_data``: recorded shards whose point clouds calibrate "openvino_int8"
    (``ServoConfig.calibration_data``), read only for that runtime."""
    if model_name == "oracle":
        return OraclePoseModel(station.GetSubsystemByName("plant"), dt)
    from ..learning.training import CheckpointError, CheckpointMismatch, load_model
    from ..sim.station import camera_intrinsics
    from .servo_models import LearnedPoseModel, PointSpaceModel

    path = _checkpoint_file(model_name)
    c = station_config.camera
    net, checkpoint = load_model(path, resolution=(c.height, c.width),
                                 intrinsics=camera_intrinsics(station_config))
    trained_pose = checkpoint.get("data", {}).get("camera_pose")
    if trained_pose is not None:
        here = station.GetSubsystemByName("camera").default_X_PB().GetAsMatrix4()
        offset = np.linalg.norm(np.asarray(trained_pose)[:3, 3] - here[:3, 3])
        if offset > 0.05:
            raise CheckpointMismatch(
                f"checkpoint {path} was trained with the camera {offset:.3f} m from where "
                "this station's camera is; use the config it was trained with.")
    if net.config.family == "sepn":
        data_dt = checkpoint.get("data", {}).get("dt")
        if not data_dt:
            raise CheckpointError(f"checkpoint {path} does not say how far apart its training "
                                  "frames were (data.dt): retrain it with scripts/train.py.")
        calibration = None
        if runtime == "openvino_int8":
            from .runtimes import calibration_points

            if not calibration_data:
                raise ValueError("runtime 'openvino_int8' needs calibration_data: a directory "
                                 "of recorded shards at the model's resolution")
            calibration = calibration_points(calibration_data)
        return LearnedPoseModel(net, precision, horizon=data_dt / dt, runtime=runtime,
                                calibration=calibration)
    return PointSpaceModel(net, precision)


def build_servo_diagram(station_config, model_name: str, servo_config: ServoConfig,
                        meshcat=None, noise_seed: int = 0):
    """Station (noisy when ``station_config.noise.enabled``) + servo, in one Diagram."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_station(
        station_config, meshcat=meshcat, noise_seed=noise_seed))
    model = make_servo_model(model_name, station, station_config, 1.0 / servo_config.rate_hz,
                             servo_config.precision, servo_config.runtime,
                             servo_config.calibration_data)
    servo = builder.AddNamedSystem("servo", PoseSpaceServo(
        model, servo_config, (station_config.camera.height, station_config.camera.width)))
    builder.Connect(station.GetOutputPort("camera.point_cloud_image"),
                    servo.GetInputPort("point_cloud"))
    builder.Connect(station.GetOutputPort("baxter.position_measured"),
                    servo.GetInputPort("joint_angles"))
    builder.Connect(station.GetOutputPort("camera.pose"), servo.GetInputPort("camera_pose"))
    builder.Connect(station.GetOutputPort("camera.part_image"), servo.GetInputPort("part_image"))
    builder.Connect(station.GetOutputPort("baxter.link_poses_in_camera"),
                    servo.GetInputPort("link_poses"))
    builder.Connect(servo.GetOutputPort("joint_velocities"),
                    station.GetInputPort("baxter.velocity_command"))
    for name in ("pose_error", "done", "failed"):
        builder.ExportOutput(servo.GetOutputPort(name), f"servo.{name}")
    diagram = builder.Build()
    diagram.set_name("servo_loop")
    return diagram, station, servo, model


def observe(station, station_context) -> dict:
    """Everything a servo model may read, from the station as it is now (renders)."""
    return {
        "point_cloud": station.GetOutputPort("camera.point_cloud_image")
        .Eval(station_context).copy(),
        "part_image": station.GetOutputPort("camera.part_image").Eval(station_context).copy(),
        "link_poses": station.GetOutputPort("baxter.link_poses_in_camera")
        .Eval(station_context).copy(),
        "joint_angles": station.GetOutputPort("baxter.position_measured")
        .Eval(station_context).copy(),
        "X_CW": station.GetOutputPort("camera.pose").Eval(station_context).inverse()
        .GetAsMatrix4(),
    }


@contextlib.contextmanager
def torch_threads(n: int):
    """Torch runs on ``n`` threads inside, as before outside: a convolution's sums are
    ordered by its thread count, and a servo near its tolerance can tip either way."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def run_task(station_config, model_name: str, method: str, task: ServoTask,
             servo_overrides: dict | None = None, meshcat=None, progress=None,
             on_built=None) -> dict:
    """Servos ``task`` to completion and returns its record (joint errors per iteration).

    ``on_built(diagram)``, if given, is called with the loop's Diagram before it runs (to
    draw it, say)."""
    config = servo_config_for(model_name, method, **(servo_overrides or {}))
    seed = zlib.crc32(task.name.encode())  # each task its own, repeatable, sensor noise
    diagram, station, servo, model = build_servo_diagram(station_config, model_name, config,
                                                         meshcat, noise_seed=seed)
    check_task(station, task)
    if on_built is not None:
        on_built(diagram)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station_context = station.GetMyMutableContextFromRoot(context)
    servo_context = servo.GetMyMutableContextFromRoot(context)
    if station_config.noise.enabled:
        jitter_camera(station, station_context, station_config.noise,
                      np.random.default_rng(seed))

    # The target: what the servo's model makes of the station at the goal configuration.
    # Joints the servo does not control stay at their start values in the target frame
    # (a six-joint servo cannot turn w2, so a goal image with another w2 is unreachable and
    # would pull the other joints, w0 above all, away from their goals to compensate).
    target_q = np.asarray(task.goal, float).copy()
    held = [j for j in range(len(target_q)) if j not in set(config.controlled_joints)]
    target_q[held] = np.asarray(task.start, float)[held]
    set_arm_positions(station, station_context, target_q)
    target = model.target_from(observe(station, station_context))
    set_arm_positions(station, station_context, task.start)
    servo.set_target(servo_context, target)

    period = 1.0 / config.rate_hz
    start = time.perf_counter()
    if meshcat is not None:
        meshcat.StartRecording(frames_per_second=30.0)
    steps = 0
    with torch_threads(config.threads):
        while not servo.state(servo_context).done and steps <= config.max_steps + 1:
            simulator.AdvanceTo((steps + 1) * period - 1e-9)
            steps += 1
            if progress is not None:
                progress(servo.state(servo_context))
    wall = time.perf_counter() - start
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    state = servo.state(servo_context)
    q_final = station.GetOutputPort("baxter.position_measured").Eval(station_context)
    goal = np.asarray(task.goal)
    history = np.array(state.joint_history + [q_final])
    joint_errors_deg = np.degrees(np.abs(history - goal))
    final = joint_errors_deg[-1]
    joints = config.controlled_joints
    return {
        "task": task.name, "model": model_name, "method": method, "model_inputs": model.reads,
        "success": bool(np.all(final[joints] < SUCCESS_DEG)),
        "iterations": len(state.errors), "stop_reason": state.reason,
        "servo_failed": bool(state.failed),
        "model_surprise": [list(x) for x in state.surprise],
        "final_joint_error_deg": final.round(3).tolist(),
        "initial_mean_error_deg": float(joint_errors_deg[0][joints].mean()),
        "final_mean_error_deg": float(final[joints].mean()),
        "pose_errors": [float(e) for e in state.errors],
        "joint_errors_deg": joint_errors_deg.round(4).tolist(),
        "controlled_joints": list(joints),
        "target_positions": target_q.round(6).tolist(),
        "noisy": bool(station_config.noise.enabled),
        "control_hz": len(state.errors) / wall if wall > 0 else float("nan"),
        "wall_s": wall,
    }
