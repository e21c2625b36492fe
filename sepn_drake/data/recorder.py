"""The recorder: the station driven by recorded motions, frame by frame, into shards.

Shard i is seeded by ``(recording.seed, i)`` only, so the same command gives identical data
whatever the number of workers, processes or machines that record it. The station is the
one that servoing uses: with ``noise.enabled`` its own noise systems perturb the depth and
the commands, and the recorder only seeds them and jitters the camera per trajectory.
"""

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from ..config import NUM_JOINTS, StationConfig
from ..files import fsync_dir, write_failure
from ..sim import object_scene
from ..sim.noise import noisy_depth
from ..sim.resize import area_resize
from ..sim.station import (
    arm_instance,
    arm_kinematics,
    camera_geometry,
    command_in_frame,
    jitter_camera,
    make_station,
    num_moving_parts,
    set_arm_positions,
    set_noise_seeds,
)
from .motions import MotionGenerator, frame_commands
from .shards import ShardError, ShardWriter, frames_per_shard, shard_metadata, shard_name


def object_moved(poses: np.ndarray, config) -> np.ndarray:
    """(T,) bool: whether the object moves from frame k to k + 1 (more than
    ``object.moved_translation`` m or ``object.moved_rotation`` rad); the last frame False."""
    moved = np.zeros(len(poses), bool)
    for k in range(len(poses) - 1):
        distance, angle = object_scene.planar_error(poses[k], poses[k + 1])
        moved[k] = distance > config.moved_translation or angle > config.moved_rotation
    return moved


def shard_seed(config: StationConfig, index: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(config.recording.seed), int(index)])


def single_threaded_rendering() -> None:
    """Asks Mesa's llvmpipe (the CPU renderer behind EGL) to rasterise in the calling thread.

    Its worker threads cost more than they give on these small images (one recorder runs
    about 20% faster without them), and parallel recorders then do not fight over the
    cores. Takes effect only before the first renderer of the process is made; an
    ``LP_NUM_THREADS`` already in the environment wins.
    """
    os.environ.setdefault("LP_NUM_THREADS", "0")


class Recorder:
    """One station and simulator; records trajectories and writes shards."""

    def __init__(self, config: StationConfig):
        config.validate()
        self.config = config
        self.station = make_station(config)
        self.simulator = Simulator(self.station)
        self.context = self.simulator.get_mutable_context()
        self.plant = self.station.GetSubsystemByName("plant")
        self.camera = self.station.GetSubsystemByName("camera")
        self.camera_context = self.camera.GetMyMutableContextFromRoot(self.context)
        self.X_WC = np.asarray(self.camera.GetX_PB(self.camera_context).GetAsMatrix4())
        self.geometry = camera_geometry(self.station)
        self.intrinsics, self.sensor_intrinsics = self.geometry.model, self.geometry.sensor
        self.dt = 1.0 / config.camera.fps
        self.has_object = config.object is not None
        self.num_parts = num_moving_parts(self.plant)
        # IK plans on the arm's kinematics alone (the object's free body is not the arm's).
        self._kinematics = arm_kinematics(config) if self.has_object else None
        kinematic_plant = self._kinematics.GetSubsystemByName("plant") if self.has_object \
            else self.plant
        self.motions = MotionGenerator(config, kinematic_plant,
                                       kinematic_plant.GetVelocityUpperLimits(),
                                       self.X_WC, self.intrinsics)
        port = self.station.GetOutputPort
        self._ports = {name: port(name) for name in (
            "baxter.position_measured", "baxter.velocity_measured", "baxter.position_commanded",
            "baxter.link_poses_in_camera", "camera.point_cloud_image", "camera.part_image",
            "camera.part_share", "camera.part_moments", "sensor.depth_image",
            "sensor.part_image") + (("object.pose_in_camera", "query_object")
                                    if self.has_object else ())}
        self._plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self._depth_seed = None  # per trajectory: the noisy copy's depth-noise seed
        self._command = self.station.GetInputPort("baxter.velocity_command")

    def _eval(self, name):
        return self._ports[name].Eval(self.context)

    def _reset(self, noise_seed: np.random.SeedSequence) -> np.ndarray:
        """Time 0 and the camera at its pose; with noise on, the camera jittered and the
        station's depth and command noise seeded for this trajectory. Returns X_WC."""
        self.context.SetTime(0.0)
        self.camera.SetX_PB(self.camera_context, RigidTransform(self.X_WC))
        jitter, depth, command = noise_seed.spawn(3)
        self._depth_seed = int(depth.generate_state(1)[0])
        if not self.config.noise.enabled:
            return self.X_WC
        jitter_camera(self.station, self.context, self.config.noise,
                      np.random.default_rng(jitter))
        set_noise_seeds(self.station, self.context, int(depth.generate_state(1)[0]),
                        int(command.generate_state(1)[0]))
        return np.asarray(self.camera.GetX_PB(self.camera_context).GetAsMatrix4())

    def _read_frame(self, out: dict, k: int) -> np.ndarray:
        """Stores frame k of what the station shows now; returns the position command."""
        out["time"][k] = self.context.get_time()
        out["position"][k] = self._eval("baxter.position_measured")
        out["velocity"][k] = self._eval("baxter.velocity_measured")
        q_cmd = self._eval("baxter.position_commanded").copy()
        out["position_commanded"][k] = q_cmd
        out["link_poses"][k] = self._eval("baxter.link_poses_in_camera")
        out["points"][k] = self._eval("camera.point_cloud_image")
        out["parts"][k] = self._eval("camera.part_image")
        out["part_share"][k] = self._eval("camera.part_share")
        out["part_moments"][k] = self._eval("camera.part_moments")
        if self.has_object:
            out["object_pose"][k] = self._eval("object.pose_in_camera")
        if self.config.recording.noisy_copy:
            # The noisy sensor's reading of the same frame, drawn as its NoisyDepthImage
            # draws it: noise at the sensor's resolution, then the resize.
            rng = np.random.default_rng([self._depth_seed, k])
            depth = noisy_depth(self._eval("sensor.depth_image").data[:, :, 0],
                                self.config.noise, rng)
            noisy = area_resize(depth, self._eval("sensor.part_image"),
                                self.sensor_intrinsics, self.geometry.factor,
                                num_parts=self.num_parts)
            for name in ("points", "parts", "part_moments"):
                out[f"noisy_{name}"][k] = noisy[name]
        return q_cmd

    def record_trajectory(self, seed: np.random.SeedSequence, frames: int,
                          progress: Callable[[int], None] | None = None) -> dict:
        """Records ``frames`` frames from a random reset pose; returns arrays and attrs."""
        motion_seed, noise_seed = seed.spawn(2)
        rng = np.random.default_rng(motion_seed)
        X_WC = self._reset(noise_seed)
        q0 = self.motions.sample_start(rng)
        set_arm_positions(self.station, self.context, q0)
        placement = None
        if self.has_object:
            q0, placement = self._place_object(q0, np.random.default_rng(seed.spawn(1)[0]),
                                               rng)
        self._command.FixValue(self.context, np.zeros(NUM_JOINTS))
        self.simulator.Initialize()

        H, W = self.intrinsics.height, self.intrinsics.width
        out = {"points": np.zeros((frames, 3, H, W), np.float32),
               "parts": np.zeros((frames, H, W), np.uint8),
               "part_share": np.zeros((frames, H, W), np.float32),
               "part_moments": np.zeros((frames, self.num_parts, 4, H, W), np.float32),
               "link_poses": np.zeros((frames, NUM_JOINTS, 4, 4)),
               "time": np.zeros(frames)}
        if self.config.recording.noisy_copy:
            out["noisy_points"] = np.zeros_like(out["points"])
            out["noisy_parts"] = np.zeros_like(out["parts"])
            out["noisy_part_moments"] = np.zeros_like(out["part_moments"])
        for name in ("position", "velocity", "position_commanded", "command",
                     "command_applied"):
            out[name] = np.zeros((frames, NUM_JOINTS))
        if self.has_object:
            out["object_pose"] = np.zeros((frames, 4, 4))
        motions, commands = [], np.zeros((0, NUM_JOINTS))
        for k in range(frames):
            if k > 0:
                self.simulator.AdvanceTo(k * self.dt)
            q_cmd = self._read_frame(out, k)
            if len(commands) == 0:
                X_WO = object_scene.object_pose_in_world(self.plant, self._plant_context) \
                    if self.has_object else None
                motion = self.motions.next_motion(q_cmd, rng, X_WO)
                commands = frame_commands(motion, self.dt)
                motions.append({"kind": motion.kind, "start_frame": k,
                                "frames": len(commands),
                                "joints": [int(j) for j in motion.joints]})
            u, commands = commands[0], commands[1:]
            self._command.FixValue(self.context, u)
            out["command"][k] = u
            out["command_applied"][k] = command_in_frame(self.station, self.context, k)
            if progress is not None:
                progress(1)
        attrs = {"camera_pose": X_WC, "start_positions": q0, "motions": json.dumps(motions)}
        if self.has_object:
            out["object_moved"] = object_moved(out["object_pose"], self.config.object)
            attrs["object_start"] = np.array([*placement[0], placement[1]])
        return {"data": out, "attrs": attrs}

    def _place_object(self, q0: np.ndarray, place_rng: np.random.Generator,
                      motion_rng: np.random.Generator, attempts: int = 100):
        """Places the box (seeded by ``place_rng``) where neither it nor the table touches
        the arm at q0, drawing a new q0 (from the motions' generator) when 10 placements
        fail. Returns (q0, (xy, yaw))."""
        o = self.config.object
        query = self._ports["query_object"]
        for attempt in range(attempts):
            if attempt and attempt % 10 == 0:
                q0 = self.motions.sample_start(motion_rng)
                set_arm_positions(self.station, self.context, q0)
            xy, yaw = object_scene.sample_placement(o, place_rng)
            object_scene.set_object_pose(self.plant, self._plant_context,
                                         object_scene.rest_pose(o, xy, yaw))
            if not object_scene.arm_contacts(self.plant, query.Eval(self.context),
                                             arm_instance(self.plant)):
                return q0, (xy, yaw)
        raise RuntimeError(f"no placement of the object clear of the arm in {attempts} tries; "
                           "check object.region_center against sampling.center.")

    def record_shard(self, index: int, out_dir: str | Path,
                     progress: Callable[[int], None] | None = None) -> dict:
        """Records shard ``index`` into ``out_dir`` atomically; returns timing stats."""
        out_dir = Path(out_dir)
        final = out_dir / shard_name(index)
        tmp = out_dir / f"{final.name}.partial-{os.getpid()}"
        rec = self.config.recording
        seeds = shard_seed(self.config, index).spawn(rec.trajectories_per_shard)
        t_start, cpu_start = time.time(), time.process_time()
        try:
            meta = shard_metadata(self.config, self.intrinsics, self.X_WC, index,
                                  self.sensor_intrinsics)
            with ShardWriter(tmp, meta, rec.compression_level) as writer:
                for j, seed in enumerate(seeds):
                    writer.add_trajectory(j, self.record_trajectory(
                        seed, rec.trajectory_frames, progress))
            os.replace(tmp, final)
            fsync_dir(out_dir)
        except BaseException as e:
            tmp.unlink(missing_ok=True)
            if isinstance(e, OSError):
                raise ShardError(write_failure(
                    e, "the finished shards are kept", "to record only the shards left",
                    final)) from e
            raise
        return {"index": index, "frames": frames_per_shard(self.config), "start": t_start,
                "end": time.time(), "cpu": time.process_time() - cpu_start}
