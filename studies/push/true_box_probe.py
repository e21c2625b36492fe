"""A diagnostic, not a servo: the push servo with the box's true pose in place of the
encoder's (current and goal), the arm's poses and the transition still the model's.

Does the learned push servo fail on the box's estimate or on the rest (the planner, the
transition, the arm's poses)? Run on development tasks only:

    python studies/push/true_box_probe.py models/checkpoints/push/push_sepn_ja.pt \
        --tasks diagrams/push_tasks_dev_seed8.yaml --n 6
"""

import argparse

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from sepn_drake.config import DIAGRAMS_DIR, load_station_config
from sepn_drake.control.encoder import PoseEncoder
from sepn_drake.control.push_servo import (
    OBJECT_CHANNEL,
    PushMPC,
    PushServoConfig,
    fingertip_in_hand,
)
from sepn_drake.control.servo_models import LearnedPoses, LearnedTransition
from sepn_drake.experiments.push_loop import run_push_task
from sepn_drake.experiments.push_tasks import load_push_tasks
from sepn_drake.learning.checkpoints import load_model
from sepn_drake.sim.camera import configured_camera_pose
from sepn_drake.sim.object_scene import canonical_pose
from sepn_drake.sim.station import station_plant


class TrueBox(LeafSystem):
    """Poses (K, 3, 4) with the box's channel replaced by a true pose (camera frame): the
    input's (``object_pose_in_camera``) or a fixed one (``fixed``)."""

    def __init__(self, K: int, fixed=None):
        super().__init__()
        self.fixed = fixed
        self._poses = self.DeclareAbstractInputPort(
            "poses", AbstractValue.Make(np.zeros((K, 3, 4), np.float32)))
        self._box = None if fixed is not None else self.DeclareAbstractInputPort(
            "object_pose_in_camera", AbstractValue.Make(np.eye(4)))
        self.DeclareAbstractOutputPort(
            "poses", lambda: AbstractValue.Make(np.zeros((K, 3, 4), np.float32)), self._calc)

    def _calc(self, context, output):
        poses = np.array(self._poses.Eval(context), np.float32)
        X = self.fixed if self._box is None else self._box.Eval(context)
        poses[OBJECT_CHANNEL] = canonical_pose(X, 4)[:3]
        output.set_value(poses)


class ProbeServo(Diagram):
    def __init__(self, net, checkpoint, config, plant):
        super().__init__()
        c = PushServoConfig()
        self._X_WC = configured_camera_pose(config.camera)
        poses = LearnedPoses(net, "fp32", threads=1)
        transition = LearnedTransition(net, float(checkpoint["data"]["dt"]) * c.rate_hz)
        normal = self._X_WC[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        b = DiagramBuilder()
        encoder = b.AddSystem(PoseEncoder(poses))
        goal_encoder = b.AddSystem(PoseEncoder(poses))
        K = net.config.num_parts
        box = b.AddSystem(TrueBox(K))
        self._goal_box = b.AddSystem(TrueBox(K, fixed=np.eye(4)))
        mpc = b.AddSystem(PushMPC(transition, c, normal, fingertip_in_hand(plant),
                                  0.5 * config.object.size[0]))
        b.Connect(encoder.GetOutputPort("poses"), box.GetInputPort("poses"))
        b.Connect(goal_encoder.GetOutputPort("poses"), self._goal_box.GetInputPort("poses"))
        b.Connect(box.GetOutputPort("poses"), mpc.GetInputPort("poses"))
        b.Connect(self._goal_box.GetOutputPort("poses"), mpc.GetInputPort("goal_poses"))
        b.ExportInput(encoder.GetInputPort("point_cloud"), "point_cloud")
        b.ExportInput(goal_encoder.GetInputPort("point_cloud"), "goal_point_cloud")
        b.ExportInput(box.GetInputPort("object_pose_in_camera"), "object_pose_in_camera")
        if net.config.joint_angles:
            b.ExportInput(encoder.GetInputPort("joint_angles"), "joint_angles")
            b.ExportInput(goal_encoder.GetInputPort("joint_angles"), "goal_joint_angles")
        b.ExportOutput(mpc.GetOutputPort("joint_velocities"), "velocity_command")
        b.ExportOutput(mpc.GetOutputPort("done"), "done")
        b.BuildInto(self)

    def set_goal(self, context, X_WO):
        self._goal_box.fixed = np.linalg.inv(self._X_WC) @ np.asarray(X_WO)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model")
    parser.add_argument("--tasks", default=str(DIAGRAMS_DIR / "push_tasks_dev_seed8.yaml"))
    parser.add_argument("--n", type=int, default=6)
    args = parser.parse_args()
    config = load_station_config(DIAGRAMS_DIR / "push.yaml")
    net, checkpoint = load_model(args.model)

    def build(config, station):
        return ProbeServo(net, checkpoint, config, station_plant(station))

    wins = 0
    for task in load_push_tasks(args.tasks)[:args.n]:
        r = run_push_task(config, task, build)
        wins += r["success"]
        print(f"{task.name}: {r['failure']}, {100 * r['position_error']:.1f} cm, "
              f"{r['angle_error_deg']:.1f} deg (start {100 * r['initial_position_error']:.1f}"
              f" cm, {r['initial_angle_error_deg']:.1f} deg)", flush=True)
    print(f"{wins}/{args.n} with the true box pose")


if __name__ == "__main__":
    main()
