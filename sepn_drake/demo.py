"""The station demo behind ``scripts/build_and_sim.py``: a scripted arm motion, recorded."""

import argparse
import json
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from .config import DIAGRAMS_DIR, dump_yaml, load_station_config
from .ground_truth import flow_from_link_poses, visibility_mask
from .station import camera_intrinsics, make_station, set_arm_positions
from .visualize import save_diagram_drawing, save_frame_figure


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

    meshcat = None
    if meshcat_replay:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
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
    K = camera_intrinsics(config)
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


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"),
                        help="station config (YAML of sepn_drake.config.StationConfig)")
    parser.add_argument("--out", default="outputs", help="output directory")
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds")
    parser.add_argument("--no-replay", action="store_true", help="skip the Meshcat replay")
    args = parser.parse_args(argv)
    summary = run_station_demo(args.config, args.out, args.duration,
                               meshcat_replay=not args.no_replay)
    for key, value in summary.items():
        print(f"{key}: {value}")
    print(f"wrote {args.out}/frames.png, diagram.*, replay.html, summary.json")
