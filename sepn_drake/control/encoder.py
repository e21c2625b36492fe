"""Pose sources for the pose-space controller, with one output port, ``poses``: the learned
encoder and the oracle's true poses."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from ..config import NUM_JOINTS
from .servo_models import point_cloud_problem


class PoseEncoder(LeafSystem):
    """An SE3-Pose-Net's pose path as a system (``pose_path``: a ``LearnedPoses``).

    Input ``point_cloud`` ((3, H, W) float32, metres, in the camera frame), and
    ``joint_angles`` (7) for a +JA net; output ``poses`` ((K, 3, 4) float32, the parts'
    poses in the camera frame). A point cloud with NaN, infinity or no depth gives NaN
    poses, which the controller stops on. The output is cached: the net runs once per new
    point cloud, when a controller's update reads it.

    With ``goal_relative`` (a ``GoalRelativeGoal``) it also reads the goal image, input
    ``goal_point_cloud`` ((3, H, W)), and gives the goal to steer to, output ``goal_poses``
    ((K, 3, 4): the encoder's poses of the goal image far from it, the current poses moved
    by the estimated difference near it) and ``goal_relative_share`` (1: the estimate's
    weight); wire ``goal_poses`` to the controller's input of that name. Two more outputs
    hold what they are made from: ``goal_image_poses`` (the goal image's own poses, cached
    until the goal image changes) and ``goal_estimate`` ((goal poses, share), computed once
    per new pair of images).

    With ``goal_image`` (and no estimator) it reads the goal image the same way and gives
    its poses as ``goal_poses`` (and ``goal_image_poses``): the goal arrives as an image,
    for a controller that reads the goal image itself (the finisher, ``own_moves``).
    """

    def __init__(self, pose_path, goal_relative=None, goal_image: bool = False):
        super().__init__()
        self._pose_path = pose_path
        self._goal_relative = goal_relative
        h, w = pose_path.image_shape
        self._cloud = self.DeclareAbstractInputPort(
            "point_cloud", AbstractValue.Make(np.zeros((3, h, w), np.float32)))
        inputs = {self.input_port_ticket(self._cloud.get_index())}
        self._q = None
        if pose_path.joint_angles:
            self._q = self.DeclareVectorInputPort("joint_angles", NUM_JOINTS)
            inputs.add(self.input_port_ticket(self._q.get_index()))
        self._blank = np.full((pose_path.num_poses, 3, 4), np.nan, np.float32)
        self._poses = self.DeclareAbstractOutputPort(
            "poses", lambda: AbstractValue.Make(self._blank), self._calc,
            prerequisites_of_calc=inputs)
        if goal_relative is not None or goal_image:
            self._goal_cloud = self.DeclareAbstractInputPort(
                "goal_point_cloud", AbstractValue.Make(np.zeros((3, h, w), np.float32)))
            goal_inputs = {self.input_port_ticket(self._goal_cloud.get_index())}
            if self._q is not None:  # a +JA net reads the current joint angles for both
                goal_inputs.add(self.input_port_ticket(self._q.get_index()))
            # The goal image's own poses, cached until the goal image changes.
            self._goal_image_poses = self.DeclareAbstractOutputPort(
                "goal_image_poses", lambda: AbstractValue.Make(self._blank),
                self._calc_goal_image, prerequisites_of_calc=goal_inputs)
        if goal_relative is None and goal_image:
            self.DeclareAbstractOutputPort(
                "goal_poses", lambda: AbstractValue.Make(self._blank),
                lambda context, out: out.set_value(self._goal_image_poses.Eval(context)),
                prerequisites_of_calc={self._goal_image_poses.cache_entry().ticket()})
        if goal_relative is not None:
            goal_inputs = goal_inputs | inputs | {self._goal_image_poses.cache_entry().ticket()}
            # goal_estimate: (goal poses, share), computed once per new pair of clouds;
            # goal_poses and goal_relative_share read it.
            self._estimate = self.DeclareAbstractOutputPort(
                "goal_estimate", lambda: AbstractValue.Make((self._blank, 0.0)),
                self._calc_goal, prerequisites_of_calc=goal_inputs)
            ticket = {self._estimate.cache_entry().ticket()}
            self.DeclareAbstractOutputPort(
                "goal_poses", lambda: AbstractValue.Make(self._blank),
                lambda context, out: out.set_value(self._estimate.Eval(context)[0]),
                prerequisites_of_calc=ticket)
            self.DeclareVectorOutputPort(
                "goal_relative_share", 1,
                lambda context, out: out.SetFromVector([self._estimate.Eval(context)[1]]),
                prerequisites_of_calc=ticket)

    def _encode(self, context, points):
        if point_cloud_problem(points):
            return self._blank
        q = None if self._q is None else self._q.Eval(context)
        return self._pose_path(points, q)

    def _calc(self, context, output):
        output.set_value(self._encode(context, self._cloud.Eval(context)))

    def _calc_goal(self, context, output):
        points, goal_points = self._cloud.Eval(context), self._goal_cloud.Eval(context)
        if point_cloud_problem(points) or point_cloud_problem(goal_points):
            output.set_value((self._blank, 0.0))
            return
        output.set_value(self._goal_relative(points, goal_points, self._poses.Eval(context),
                                             self._goal_image_poses.Eval(context)))

    def _calc_goal_image(self, context, output):
        output.set_value(self._encode(context, self._goal_cloud.Eval(context)))


class TruePoses(LeafSystem):
    """The oracle's pose source: input ``link_poses`` ((7, 4, 4), the links' true poses in
    the camera frame, the station's ``baxter.link_poses_in_camera``), output ``poses``
    ((7, 3, 4)), the port a ``PoseEncoder`` has."""

    def __init__(self):
        super().__init__()
        self._link_poses = self.DeclareAbstractInputPort(
            "link_poses", AbstractValue.Make(np.zeros((NUM_JOINTS, 4, 4))))
        self.DeclareAbstractOutputPort(
            "poses", lambda: AbstractValue.Make(np.zeros((NUM_JOINTS, 3, 4))), self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._link_poses.get_index())})

    def _calc(self, context, output):
        output.set_value(np.asarray(self._link_poses.Eval(context))[:, :3, :].copy())
