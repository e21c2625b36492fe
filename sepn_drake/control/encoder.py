"""Pose sources for the pose-space controller, with one output port, ``poses``: the learned
encoder, the oracle's true poses, and a filter that fuses an encoder's poses with its
transition's prediction."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from ..sim import se3
from ..sim.baxter_model import NUM_JOINTS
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


def project_rotations(poses: np.ndarray) -> np.ndarray:
    """(K, 3, 4) with each 3x3 block replaced by the nearest rotation (SVD)."""
    poses = np.array(poses, np.float64, copy=True)
    poses[:, :, :3] = se3.nearest_rotation(poses[:, :, :3])
    return poses


def average_poses(poses: np.ndarray) -> np.ndarray:
    """The mean of several (N, K, 3, 4) pose sets, rotations projected back onto SO(3)."""
    return project_rotations(np.mean(np.asarray(poses, np.float64), axis=0))


class PoseFilter(LeafSystem):
    """Between a ``PoseEncoder`` and a ``PoseController``: fuses the poses just encoded
    with the transition's one-period prediction of the last fused poses under the command
    the controller sent since, ``gain`` x encoded + (1 - gain) x predicted (rotations
    projected onto SO(3)), a complementary filter over the servo's own model.

    Inputs ``poses`` ((K, 3, 4), the encoder's) and ``joint_velocities`` (7, the
    controller's command); output ``poses``. The last fused poses are state in the Context,
    stored every period (``rate_hz``, first at t = 0); until the first, and whenever the
    encoded poses are not finite, the output is the encoder's."""

    def __init__(self, transition, rate_hz: float, gain: float):
        super().__init__()
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"the pose filter's gain must be in (0, 1], got {gain}.")
        self._transition, self._gain = transition, gain
        shape = (transition.num_poses, 3, 4)
        self._poses = self.DeclareAbstractInputPort(
            "poses", AbstractValue.Make(np.zeros(shape, np.float32)))
        self._command = self.DeclareVectorInputPort("joint_velocities", NUM_JOINTS)
        self._last = self.DeclareAbstractState(AbstractValue.Make(np.full(shape, np.nan)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate_hz, 0.0, self._store)
        self._out = self.DeclareAbstractOutputPort(
            "poses", lambda: AbstractValue.Make(np.zeros(shape, np.float32)), self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._poses.get_index()),
                                   self.input_port_ticket(self._command.get_index()),
                                   self.abstract_state_ticket(self._last)})

    def _calc(self, context, output):
        encoded = np.asarray(self._poses.Eval(context))
        last = context.get_abstract_state(int(self._last)).get_value()
        if not (np.all(np.isfinite(last)) and np.all(np.isfinite(encoded))):
            output.set_value(np.array(encoded, np.float32, copy=True))
            return
        predicted = self._transition.predict(last, self._command.Eval(context))
        fused = self._gain * encoded + (1.0 - self._gain) * predicted
        output.set_value(project_rotations(fused).astype(np.float32))

    def _store(self, context, state):
        state.get_mutable_abstract_state(int(self._last)).set_value(
            np.array(self._out.Eval(context), np.float64, copy=True))
