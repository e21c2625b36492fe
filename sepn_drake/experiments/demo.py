"""The main job behind ``scripts/build_and_sim.py``: servoing a task, or a scripted motion."""

import argparse
import json
import time
from pathlib import Path

import numpy as np
from pydrake.geometry import StartMeshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from ..config import (
    DIAGRAMS_DIR,
    MODELS_DIR,
    REPO_ROOT,
    ConfigError,
    dump_yaml,
    load_station_config,
)
from ..sim.ground_truth import flow_from_link_poses, visibility_mask
from ..sim.station import camera_geometry, make_station, set_arm_positions
from ..task_set import TaskError, load_tasks
from ..visualize import save_diagram_drawing, save_frame_figure
from .sweep import model_label, plot_convergence

# Trained by this project's pipeline at the CPU default (see models/checkpoints/README.md):
# the SE3-Pose-Net with joint angles, the shipped model that servos every task
# (docs/results.md); wrist/sepn_relative100.pt is the best depth-only one.
SHIPPED_MODEL = MODELS_DIR / "checkpoints" / "sepn_ja_cpu_60x80.pt"

# What --help opens with (the module docstring is for the code's readers).
DESCRIPTION = (
    "Servos one task in the simulated Baxter station and shows how it converged: by "
    "default task 0 of diagrams/tasks.yaml, with the shipped SE3-Pose-Net + joint angles "
    "and Gauss-Newton. Writes result.json (success, errors, control rate, precision), "
    "convergence.png, a Meshcat replay.html and the diagram's drawing to --out "
    "(outputs/). With --station-only it runs a scripted motion instead and writes "
    "frames.png, summary.json, the drawing and the replay.")


class ScriptedJointVelocities(LeafSystem):
    """Smooth joint-velocity commands: v_j(t) = a_j sin(2 pi f_j t), every joint moving."""

    def __init__(self, amplitudes, frequencies):
        super().__init__()
        self._a = np.asarray(amplitudes, float)
        self._f = np.asarray(frequencies, float)
        self.DeclareVectorOutputPort("velocity_command", len(self._a), self._calc)

    def _calc(self, context, output):
        output.SetFromVector(self._a * np.sin(2 * np.pi * self._f * context.get_time()))


def _snapshot(station, context):
    return {
        "depth": station.GetOutputPort("camera.depth_image").Eval(context).data[:, :, 0].copy(),
        "points": station.GetOutputPort("camera.point_cloud_image").Eval(context).copy(),
        "parts": station.GetOutputPort("camera.part_image").Eval(context).copy(),
        "poses": station.GetOutputPort("baxter.link_poses_in_camera").Eval(context).copy(),
        "q": station.GetOutputPort("baxter.position_measured").Eval(context).copy(),
    }


def run_station_demo(config_path, out_dir, duration: float = 2.0, meshcat_replay=True) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    config = load_station_config(config_path)
    (out_dir / "config.yaml").write_text(dump_yaml(config))

    meshcat = StartMeshcat() if meshcat_replay else None
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_station(config, meshcat=meshcat))
    script = builder.AddNamedSystem("scripted_motion", ScriptedJointVelocities(
        amplitudes=[0.4, 0.4, 0.6, 0.6, 1.0, 0.8, 1.0],
        frequencies=[0.3, 0.25, 0.4, 0.35, 0.5, 0.45, 0.6]))
    builder.Connect(script.get_output_port(), station.GetInputPort("baxter.velocity_command"))
    diagram = builder.Build()
    save_diagram_drawing(diagram, out_dir)

    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station_context = station.GetMyMutableContextFromRoot(context)
    set_arm_positions(station, station_context, config.arm.initial_positions)
    if meshcat is not None:
        meshcat.StartRecording(frames_per_second=30.0)

    # Two frames s = 2 apart at the camera rate, as the training pairs are.
    dt = 1.0 / config.camera.fps
    t_first = 0.5 * duration
    simulator.AdvanceTo(t_first)
    first = _snapshot(station, station_context)
    simulator.AdvanceTo(t_first + 2 * dt)
    second = _snapshot(station, station_context)
    simulator.AdvanceTo(max(duration, t_first + 2 * dt))
    K = camera_geometry(station).model
    first["flow"] = flow_from_link_poses(first["points"], first["parts"], first["poses"],
                                         second["poses"])
    visible = visibility_mask(first["points"], first["parts"], first["flow"],
                              second["points"], second["parts"], K)
    second["flow"] = None
    second["visible"] = visible
    save_frame_figure(out_dir / "frames.png", [first, second],
                      [f"t = {t_first:.3f} s", f"t + {2 * dt:.3f} s"])

    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
        (out_dir / "replay.html").write_text(meshcat.StaticHtml())

    arm = first["parts"] > 0
    summary = {
        "config": str(config_path),
        "resolution": [config.camera.height, config.camera.width],
        "simulated_s": float(context.get_time()),
        "arm_pixel_share": float(arm.mean()),
        "mean_arm_flow_cm": float(np.linalg.norm(first["flow"], axis=0)[arm].mean() * 100),
        "visible_arm_fraction": float(visible[arm].mean()),
        "joint_motion_rad": (second["q"] - first["q"]).tolist(),
        "wall_s": time.perf_counter() - start,
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def run_servo_demo(config_path, out_dir, model: str, method: str, task_index: int,
                   tasks_path, meshcat_replay=True) -> dict:
    """Servos one task in the station and writes result.json, a convergence plot, the
    diagram drawing and a Meshcat replay."""
    from .closed_loop import run_task  # torch: not needed by --station-only

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = load_station_config(config_path)
    (out_dir / "config.yaml").write_text(dump_yaml(config))
    tasks = load_tasks(tasks_path)
    if not 0 <= task_index < len(tasks):
        raise TaskError(f"--task {task_index} is not in 0..{len(tasks) - 1} ({tasks_path}).")
    task = tasks[task_index]
    meshcat = StartMeshcat() if meshcat_replay else None

    def progress(run):
        if run.errors and (len(run.errors) % 10 == 1 or run.state.done):
            q = run.joint_positions()[-1]  # what the step read
            joints = run.loop.controller.controlled_joints  # a depth-only servo holds w2
            err = np.degrees(np.abs(q - np.asarray(task.goal)))[joints].mean()
            print(f"  iteration {len(run.errors):3d}  pose error {run.errors[-1]:.4g}  "
                  f"mean joint error {err:5.2f} deg ({len(joints)} controlled joints)",
                  flush=True)

    print(f"servoing {task.name} with {model} ({method})")
    result = run_task(config, model, method, task, meshcat=meshcat, progress=progress,
                      on_built=lambda diagram: save_diagram_drawing(diagram, out_dir))
    if meshcat is not None:
        (out_dir / "replay.html").write_text(meshcat.StaticHtml())
    result["model"] = model_label(model)  # the figure's legend: the short name, no path
    plot_convergence([result], out_dir / "convergence.png",
                     title=task_title(task_index, task.name, tasks_path))
    record = {k: result[k] for k in ("task", "model", "model_inputs", "method", "success",
                                     "iterations",
                                     "final_joint_error_deg", "control_hz", "stop_reason",
                                     "initial_mean_error_deg", "final_mean_error_deg",
                                     "precision")}
    record["checkpoint"] = None if model == "oracle" else str(model)
    record["period_ms"] = _period_parts(config_path, config, model)
    (out_dir / "result.json").write_text(json.dumps(record, indent=1))
    return record


def task_title(index: int, name: str, tasks_path) -> str:
    """The convergence figure's title: which task of which file ("task 0
    (diagrams/tasks.yaml)"; the task's name too where it is not "task<index>")."""
    path = Path(tasks_path).resolve()
    shown = path.relative_to(REPO_ROOT) if path.is_relative_to(REPO_ROOT) else tasks_path
    return f"task {index} ({shown})" + ("" if name == f"task{index}" else f": {name}")


def _period_parts(config_path, config, model: str) -> dict | None:
    """For an SE3-Pose-Net: what each part of a servo period costs here (median ms over 30
    periods, ``loop_timing.closed_loop_parts``), so the control rate can be read as
    simulation + software rendering + the step; None for the oracle and point-space nets."""
    from .closed_loop import load_servo_model
    from .loop_timing import closed_loop_parts

    net = load_servo_model(model, config).net
    if net is None or net.config.family != "sepn":
        return None
    c = config.camera
    sensor = (c.sensor_height, c.sensor_width) if c.sensor_height else None
    parts = closed_loop_parts(config_path, c.height, c.width, sensor, frames=30, net=net)
    bound = parts.pop("bound")
    print("per period: " + ", ".join(f"{k} {v:.1f} ms" for k, v in parts.items()
                                     if k not in ("sensor", "real_camera"))
          + f" (bounded by {bound}); a real camera would leave {parts['real_camera']:.1f} ms "
          f"({1000 / parts['real_camera']:.0f} Hz)")
    return {**{k: round(v, 3) for k, v in parts.items()}, "bound": bound}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="build_and_sim.py", description=DESCRIPTION)
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"),
                        help="station config (YAML of sepn_drake.config.StationConfig)")
    parser.add_argument("--out", default="outputs", help="output directory")
    parser.add_argument("--station-only", action="store_true",
                        help="no servo: a scripted motion, with frames, flow and a replay")
    parser.add_argument("--duration", type=float, default=2.0,
                        help="simulated seconds of the scripted motion (--station-only)")
    parser.add_argument("--model", default=str(SHIPPED_MODEL),
                        help="a checkpoint (.pt; default: the SE3-Pose-Net + joint angles "
                        "shipped in models/checkpoints; the best depth-only one is "
                        "models/checkpoints/wrist/sepn_relative100.pt) or 'oracle' (true "
                        "link poses)")
    # servo_config.METHODS, spelt out: importing it loads torch, which --station-only avoids.
    parser.add_argument("--method", default="gn", choices=["gn", "backprop", "mpc"])
    parser.add_argument("--task", type=int, default=0, help="index into the tasks file")
    parser.add_argument("--tasks", default=str(DIAGRAMS_DIR / "tasks.yaml"))
    parser.add_argument("--no-replay", action="store_true", help="skip the Meshcat replay")
    args = parser.parse_args(argv)
    # These errors name the file and the fix: a traceback would only bury the message.
    if args.station_only:
        try:
            summary = run_station_demo(args.config, args.out, args.duration,
                                       meshcat_replay=not args.no_replay)
        except ConfigError as e:
            parser.exit(1, f"build_and_sim.py: error: {e}\n")
        for key, value in summary.items():
            print(f"{key}: {value}")
        print(f"wrote {args.out}/frames.png, diagram.*, "
              f"{'' if args.no_replay else 'replay.html, '}summary.json")
        return
    from ..learning.checkpoints import CheckpointError  # torch: not needed by --station-only

    try:
        record = run_servo_demo(args.config, args.out, args.model, args.method, args.task,
                                args.tasks, meshcat_replay=not args.no_replay)
    except (ConfigError, TaskError, CheckpointError, FileNotFoundError) as e:
        parser.exit(1, f"build_and_sim.py: error: {e}\n")
    print(json.dumps(record, indent=1))
    print(f"wrote {args.out}/result.json, convergence.png, diagram.*"
          + ("" if args.no_replay else ", replay.html"))
