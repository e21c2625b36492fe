#!/usr/bin/env python
"""Servo Baxter's arm to a goal depth image, in a diagram built here from the parts.

The goal is what a second camera sees: a second station, its arm at the goal
configuration, rendered once (any (3, H, W) point cloud of the scene would do, such as
a recorded frame). Two PoseEncoders of one SE3-Pose-Net turn the live point cloud and
the goal point cloud into poses; a PoseController (Gauss-Newton) or a PoseMPC (the
planner, ``--method mpc``: the same ports) sends joint velocities to the station's
velocity integrator until the live poses reach the goal poses. For a depth-only model the
controller then finishes from its own small moves (``own_moves``, ``docs/servoing.md``): it
reads the live and the goal image itself, on its ``point_cloud`` and ``goal_point_cloud``
ports (``--no-own-moves``: the pose step alone).

    python examples/servo_to_goal_image.py [--model CKPT] [--method gn|mpc] [--task 0] \
        [--max-steps 200] [--goal-relative models/checkpoints/goal_relative/goal_relative.pt]

With ``--goal-relative`` one encoder reads both images: the goal image on its
``goal_point_cloud`` port, and its ``goal_poses`` output (near the goal, the current poses
moved by the goal-relative estimator's difference) is the controller's goal.

A +JA model's goal encoder also reads joint angles: here those of the goal
configuration, from a constant source (``--goal-relative`` serves depth-only models only).
"""

import argparse
import sys

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from sepn_drake.config import DIAGRAMS_DIR, MODELS_DIR, ConfigError, load_station_config
from sepn_drake.control.controller import PoseController, PoseMPC
from sepn_drake.control.encoder import PoseEncoder
from sepn_drake.control.runtimes import compute_threads
from sepn_drake.control.servo_models import GoalRelativeGoal, LearnedPoses, LearnedTransition
from sepn_drake.experiments.closed_loop import (
    goal_configuration,
    load_servo_model,
    make_servo_station,
    servo_config_for,
)
from sepn_drake.learning.checkpoints import CheckpointError
from sepn_drake.learning.goal_relative import load_goal_relative
from sepn_drake.sim.station import make_station, set_arm_positions
from sepn_drake.task_set import TaskError, load_tasks

# The best depth-only model, chosen on development sets (studies/wrist, docs/results.md).
DEPTH_ONLY = MODELS_DIR / "checkpoints" / "wrist" / "sepn_relative100.pt"


def goal_point_cloud(station_config, q_goal) -> np.ndarray:
    """The goal image: a second station's camera, with its arm at ``q_goal``."""
    station = make_station(station_config)
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, q_goal)
    return station.GetOutputPort("camera.point_cloud_image").Eval(context).copy()


def build(station_config, model, servo_config, goal_cloud, q_goal, goal_relative=None):
    """Station, live encoder, goal image -> goal encoder, controller -> station; with
    ``goal_relative`` (a GoalRelativeGoal) the live encoder reads the goal image too and
    gives the controller its goal."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_servo_station(station_config))
    pose_path = LearnedPoses(model.net, servo_config.runtime.precision)  # one net for both
    encoder = builder.AddNamedSystem("encoder", PoseEncoder(pose_path, goal_relative))
    goal_image = builder.AddNamedSystem(
        "goal_image", ConstantValueSource(AbstractValue.Make(goal_cloud)))
    transition = LearnedTransition(model.net, model.horizon(1.0 / servo_config.rate_hz))
    system = PoseMPC if servo_config.method == "mpc" else PoseController
    cloud = station.GetOutputPort("camera.point_cloud_image")
    controller = builder.AddNamedSystem("controller", system(
        transition, servo_config, image_shape=goal_cloud.shape[1:]))
    builder.Connect(cloud, encoder.GetInputPort("point_cloud"))
    if controller.HasInputPort("goal_point_cloud"):  # the finisher reads both images
        builder.Connect(cloud, controller.GetInputPort("point_cloud"))
        builder.Connect(goal_image.get_output_port(), controller.GetInputPort("goal_point_cloud"))
    if model.joint_angles:
        builder.Connect(station.GetOutputPort("baxter.position_measured"),
                        encoder.GetInputPort("joint_angles"))
    builder.Connect(encoder.GetOutputPort("poses"), controller.GetInputPort("poses"))
    builder.Connect(controller.GetOutputPort("joint_velocities"),
                    station.GetInputPort("baxter.velocity_command"))
    if goal_relative is not None:
        builder.Connect(goal_image.get_output_port(), encoder.GetInputPort("goal_point_cloud"))
        builder.Connect(encoder.GetOutputPort("goal_poses"),
                        controller.GetInputPort("goal_poses"))
        return builder.Build(), station, controller
    goal_encoder = builder.AddNamedSystem("goal_encoder", PoseEncoder(pose_path))
    builder.Connect(goal_image.get_output_port(), goal_encoder.GetInputPort("point_cloud"))
    if model.joint_angles:
        goal_q = builder.AddNamedSystem("goal_joint_angles", ConstantVectorSource(q_goal))
        builder.Connect(goal_q.get_output_port(), goal_encoder.GetInputPort("joint_angles"))
    builder.Connect(goal_encoder.GetOutputPort("poses"), controller.GetInputPort("goal_poses"))
    return builder.Build(), station, controller


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=str(DEPTH_ONLY), help="an SE3-Pose-Net checkpoint")
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"))
    parser.add_argument("--tasks", default=str(DIAGRAMS_DIR / "tasks.yaml"))
    parser.add_argument("--method", default="gn", choices=["gn", "backprop", "mpc"])
    parser.add_argument("--task", type=int, default=0, help="start and goal: this task's")
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--no-own-moves", action="store_true",
                        help="the pose step alone, without the finisher")
    parser.add_argument("--goal-relative", default="",
                        help="a goal-relative estimator checkpoint (near the goal the servo "
                        "steers by it: docs/servoing.md)")
    args = parser.parse_args(argv)
    try:  # a bad file, model or task number: one line naming it
        config = load_station_config(args.config)
        model = load_servo_model(args.model, config)
        tasks = load_tasks(args.tasks)
        estimator = load_goal_relative(args.goal_relative)[0] if args.goal_relative else None
    except (ConfigError, CheckpointError, TaskError, FileNotFoundError) as e:
        parser.error(str(e))
    if model.net is None or model.net.config.family != "sepn":
        parser.error(f"--model {args.model} is not an SE3-Pose-Net checkpoint")
    if not 0 <= args.task < len(tasks):
        parser.error(f"--task {args.task}: {args.tasks} holds tasks 0 to {len(tasks) - 1}")
    overrides = {"stop.max_steps": args.max_steps}
    if args.no_own_moves:
        overrides["own_moves.enabled"] = False
    servo_config = servo_config_for(model, args.method, overrides)
    task = tasks[args.task]
    q_goal = goal_configuration(task, servo_config)  # w2 held for a six-joint servo
    goal_relative = None
    if estimator is not None:
        settings = servo_config.goal_relative
        goal_relative = GoalRelativeGoal(estimator, settings.near_deg, settings.far_deg,
                                         settings.links)
    diagram, station, controller = build(config, model, servo_config,
                                         goal_point_cloud(config, q_goal), q_goal, goal_relative)

    simulator = Simulator(diagram)
    set_arm_positions(station, station.GetMyMutableContextFromRoot(
        simulator.get_mutable_context()), task.start)
    controller_context = controller.GetMyContextFromRoot(simulator.get_context())
    errors, steps = [], 0
    with compute_threads(servo_config.runtime.threads):
        while not controller.state(controller_context).done:
            # To just before the controller's next step: the one before it has run.
            steps += 1
            simulator.AdvanceTo(steps / servo_config.rate_hz - 1e-9)
            state = controller.state(controller_context)
            if state.iterations > len(errors):  # a pose step (the finisher's moves are not)
                errors.append(state.error)
            if steps % 30 == 1:
                print(f"step {steps:4d}  pose error {state.error:.4g}"
                      + ("  (finishing from its own moves)" if state.own_moves else ""),
                      flush=True)
    q = station.GetOutputPort("baxter.position_measured").Eval(
        station.GetMyContextFromRoot(simulator.get_context()))
    joint_error = np.degrees(np.abs(q - q_goal))[servo_config.controlled_joints]
    state = controller.state(controller_context)
    print(f"{state.reason} after {steps} steps ({state.iterations} pose steps): pose error "
          f"{errors[0]:.4g} -> {state.error:.4g}, largest joint error "
          f"{joint_error.max():.2f} deg")
    return {"reason": state.reason, "iterations": state.iterations, "steps": steps,
            "failed": state.failed, "errors": errors, "joint_error_deg": joint_error.tolist()}


if __name__ == "__main__":
    sys.exit(1 if main()["failed"] else 0)
