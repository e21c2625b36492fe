"""A servo run's record (``closed_loop.run_task`` returns it; sweeps write it): success,
the original authors' test, why a run failed, the keep-out count, the joint errors at
every step and what the finisher did."""

import numpy as np

from ..control.mpc import box_depth
from ..control.own_moves import OwnMovesLogic
from ..control.servo_config import ServoConfig
from ..sim.baxter_model import PART_NAMES
from ..sim.station import set_arm_positions
from ..task_set import ServoTask

SUCCESS_DEG = 1.5  # every controlled joint within this of the goal (the original's rule)
# A failure is a near miss when every controlled joint is within this; else it is blind
# (the pose error where it stopped is no larger than that of BLIND_PROBE_DEG from the goal)
# or stopped early (a stop rule ended it above that).
NEAR_MISS_DEG = 3.0
BLIND_PROBE_DEG = 1.5


def success_original(final_error_deg) -> bool:
    """The original authors' test: s0, s1, e0, e1 within 1.5 degrees, w0 and w1 within 3."""
    e = np.asarray(final_error_deg, float)
    return bool(np.all(e[:4] < SUCCESS_DEG) and np.all(e[4:6] < NEAR_MISS_DEG))


def failure_class(record: dict) -> str:
    """Why a run failed ('' for a success): "near miss", "blind (<joint>)", "stopped early",
    or "keep-out" (it reached the goal through a keep-out box). Blind needs the record's
    pose errors at the stop and at the probe (``pose_error_stop``, ``pose_error_probe``);
    a run without them (point-space baselines) that is neither near nor in a box is
    "stopped early"."""
    if record["success"]:
        return ""
    joints = record["controlled_joints"]
    final = np.asarray(record["final_joint_error_deg"], float)[joints]
    if np.all(final < SUCCESS_DEG):
        return "keep-out"
    if np.all(final < NEAR_MISS_DEG):
        return "near miss"
    stop, probe = record.get("pose_error_stop"), record.get("pose_error_probe")
    if stop is not None and probe is not None and np.isfinite(stop) and stop <= probe:
        return f"blind ({PART_NAMES[joints[int(np.argmax(final))]]})"
    return "stopped early"


def true_link_origins(station, station_context, history: np.ndarray) -> np.ndarray:
    """(T, 7, 3): the links' true origins in the camera frame at each of the joint positions
    (T, 7), from the station's kinematics in a copy of its context (its camera pose kept)."""
    context = station.CreateDefaultContext()
    context.SetTimeStateAndParametersFrom(station_context)
    port = station.GetOutputPort("baxter.link_poses_in_camera")
    origins = []
    for q in history:
        set_arm_positions(station, context, q)
        origins.append(np.array(port.Eval(context)[:, :3, 3]))
    return np.asarray(origins)


def keepout_record(station, station_context, history, boxes) -> dict:
    """The steps at which a true link origin was inside a keep-out box (the box itself, no
    margin), and the origins' path where there are boxes."""
    if not boxes:
        return {"keepout_violations": 0}
    origins = true_link_origins(station, station_context, history)
    depth = box_depth(origins, np.asarray(boxes, float))
    inside = (depth > 0).any(axis=(1, 2))
    return {"keepout_violations": int(inside.sum()), "keepout_boxes": boxes,
            "keepout_min_depth_m": float(-depth.max()),
            "link_origins": origins.round(4).tolist()}


def run_record(run, model, method: str, task: ServoTask, config: ServoConfig, target_q,
               noisy: bool, wall: float) -> dict:
    """The record of a finished ``closed_loop.ServoRun`` of ``model`` (a ``ServoModel``)."""
    station = run.loop.station
    station_context = station.GetMyContextFromRoot(run.simulator.get_context())
    q_final = station.GetOutputPort("baxter.position_measured").Eval(station_context)
    history = np.vstack([run.joint_positions(), q_final])
    joint_errors_deg = np.degrees(np.abs(history - np.asarray(task.goal)))
    final = joint_errors_deg[-1]
    joints = config.controlled_joints
    state = run.state
    keepout = keepout_record(station, station_context, history, config.keepout_boxes)
    commands = np.asarray(run.commands).reshape(-1, len(task.start))
    return {
        "task": task.name, "model": model.name, "method": method, "model_inputs": model.reads,
        # A run that entered a keep-out box failed, wherever it ended.
        "success": bool(np.all(final[joints] < SUCCESS_DEG)
                        and keepout["keepout_violations"] == 0),
        "reached_goal": bool(np.all(final[joints] < SUCCESS_DEG)),
        **keepout,
        "compute_ms_mean": float(np.mean(run.compute_ms)) if run.compute_ms else float("nan"),
        "compute_ms_max": float(np.max(run.compute_ms)) if run.compute_ms else float("nan"),
        # The commands' largest joint speed (rad/s) and change from one step to the next.
        "max_joint_speed": float(np.abs(commands).max(initial=0.0)),
        "max_speed_change": float(np.abs(np.diff(commands, axis=0)).max(initial=0.0)),
        "iterations": state.iterations, "stop_reason": state.reason,
        # Every controller period the run took (pose steps and the finisher's moves).
        "steps": run.steps, "sim_time_s": run.steps * run.period,
        **OwnMovesLogic.record(state.own_moves),
        "servo_failed": bool(state.failed),
        "model_surprise": [list(x) for x in run.surprise],
        "final_joint_error_deg": final.round(3).tolist(),
        "initial_mean_error_deg": float(joint_errors_deg[0][joints].mean()),
        "final_mean_error_deg": float(final[joints].mean()),
        "pose_errors": [float(e) for e in run.errors],
        "joint_errors_deg": joint_errors_deg.round(4).tolist(),
        "controlled_joints": list(joints),
        "target_positions": target_q.round(6).tolist(),
        "noisy": noisy,
        # The learned net's precision: requested, used, and how ("set", "rule", "measured").
        "precision": run.loop.precision,
        "control_hz": state.iterations / wall if wall > 0 else float("nan"),
        "wall_s": wall,
    }
