#!/usr/bin/env python
"""Push a box to where a goal depth image shows it, in a diagram built here from the parts.

The object station (``diagrams/push.yaml``: the arm, a table and a box, one depth camera)
and the learned push servo (``control.push_servo.PushServo``: two PoseEncoders of one
object-scene SE3-Pose-Net and ``PushMPC``, MPPI over the net's transition) are wired in a
Diagram of this script's own. The goal is an image: the station rendered once with the
box (and the arm) where a push task's goal has them; the servo sees nothing else.

    python examples/push_to_goal_image.py [--model CKPT] [--task 0] [--seconds 20] \
        [--tasks diagrams/push_tasks.yaml]

A +JA model's goal encoder also reads the joint angles of the arm in the goal image, here
from a constant source.
"""

import argparse
import sys

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from sepn_drake.config import DIAGRAMS_DIR, MODELS_DIR, ConfigError, load_station_config
from sepn_drake.control.push_servo import PushServo
from sepn_drake.control.runtimes import compute_threads
from sepn_drake.experiments.push_tasks import PushTaskError, goal_depth_image, load_push_tasks
from sepn_drake.experiments.push_tasks import object_pose as task_object_pose
from sepn_drake.learning.checkpoints import CheckpointError, load_model
from sepn_drake.sim import object_scene
from sepn_drake.sim.station import make_station, set_arm_positions, station_plant

DEPTH_ONLY = MODELS_DIR / "checkpoints" / "push" / "push_sepn.pt"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=str(DEPTH_ONLY), help="object-scene checkpoint")
    parser.add_argument("--tasks", default=str(DIAGRAMS_DIR / "push_tasks.yaml"))
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args(argv)
    try:
        config = load_station_config(DIAGRAMS_DIR / "push.yaml")
        task = load_push_tasks(args.tasks)[args.task]
        net, checkpoint = load_model(args.model)
    except (ConfigError, PushTaskError, CheckpointError, FileNotFoundError, IndexError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", make_station(config,
                                                             render_hidden_bodies=False))
    servo = builder.AddNamedSystem("push_servo", PushServo(net, checkpoint, config,
                                                           station_plant(station)))
    builder.Connect(station.GetOutputPort("camera.point_cloud_image"),
                    servo.GetInputPort("point_cloud"))
    builder.Connect(servo.GetOutputPort("velocity_command"),
                    station.GetInputPort("baxter.velocity_command"))
    if net.config.joint_angles:
        builder.Connect(station.GetOutputPort("baxter.position_measured"),
                        servo.GetInputPort("joint_angles"))
        goal_q = builder.AddNamedSystem("goal_joint_angles",
                                        ConstantVectorSource(np.asarray(task.arm_goal)))
        builder.Connect(goal_q.get_output_port(), servo.GetInputPort("goal_joint_angles"))
    goal_port = builder.ExportInput(servo.GetInputPort("goal_point_cloud"), "goal_image")
    diagram = builder.Build()

    context = diagram.CreateDefaultContext()
    station_context = station.GetMyMutableContextFromRoot(context)
    plant = station_plant(station)
    plant_context = plant.GetMyMutableContextFromRoot(context)
    goal_cloud, _ = goal_depth_image(station, station_context, task, config)  # rendered once
    diagram.get_input_port(goal_port).FixValue(context, goal_cloud)
    set_arm_positions(station, station_context, task.arm_start)
    object_scene.set_object_pose(plant, plant_context, task_object_pose(config,
                                                                        task.object_start))

    simulator = Simulator(diagram, context)
    servo_context = servo.GetMyContextFromRoot(context)
    goal = task_object_pose(config, task.object_goal)
    with compute_threads(1):  # the planner's matmuls: one BLAS thread (runtimes)
        for t in np.arange(0.5, args.seconds + 1e-9, 0.5):
            simulator.AdvanceTo(t)
            distance, angle = object_scene.planar_error(
                object_scene.object_pose_in_world(plant, plant_context), goal)
            stage = int(servo.GetOutputPort("stage").Eval(servo_context)[0])
            print(f"t {t:4.1f} s  box {100 * distance:5.1f} cm, {np.degrees(angle):5.1f} deg "
                  f"from its goal  stage {stage}")
            if servo.GetOutputPort("done").Eval(servo_context)[0] > 0.5:
                break
    steps = servo.step_seconds(servo_context)
    ok = distance < 0.02 and np.degrees(angle) < 10
    print(f"{'reached' if ok else 'missed'} the goal: {100 * distance:.1f} cm, "
          f"{np.degrees(angle):.1f} deg; servo step {1e3 * np.mean(steps):.1f} ms "
          f"({1 / np.mean(steps):.0f} Hz)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
