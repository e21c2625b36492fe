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
    """

    def __init__(self, pose_path):
        super().__init__()
        self._pose_path = pose_path
        h, w = pose_path.image_shape
        self._cloud = self.DeclareAbstractInputPort(
            "point_cloud", AbstractValue.Make(np.zeros((3, h, w), np.float32)))
        inputs = {self.input_port_ticket(self._cloud.get_index())}
        self._q = None
        if pose_path.joint_angles:
            self._q = self.DeclareVectorInputPort("joint_angles", NUM_JOINTS)
            inputs.add(self.input_port_ticket(self._q.get_index()))
        self._blank = np.full((pose_path.num_poses, 3, 4), np.nan, np.float32)
        self.DeclareAbstractOutputPort("poses", lambda: AbstractValue.Make(self._blank),
                                       self._calc, prerequisites_of_calc=inputs)

    def _calc(self, context, output):
        points = self._cloud.Eval(context)
        if point_cloud_problem(points):
            output.set_value(self._blank)
            return
        q = None if self._q is None else self._q.Eval(context)
        output.set_value(self._pose_path(points, q))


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
