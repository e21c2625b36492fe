"""The servo's controller systems (LeafSystems), one ``ServoLogic`` step per period (30 Hz
by default) with its ``ServoState`` in their Context:

- ``PoseController``: Algorithm 1 (Gauss-Newton / backprop) in pose space, over a
  transition (``servo_models.LearnedTransition``, ``KinematicTransition``);
- ``PoseMPC``: the same ports, with PoseMPC's planner for its step (``servo_logic.MPCLogic``);
- ``PointSpaceController``: Algorithm 1 in point space, for the SE3-Net and flow-net
  baselines.

The loop's bookkeeping is ``servo_logic``'s, its settings ``servo_config``'s.
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from ..config import NUM_JOINTS
from .mpc import box_depth
from .own_moves import OwnMovesLogic
from .servo_config import ServoConfig
from .servo_logic import MPCLogic, PoseProblem, ServoLogic, ServoState
from .servo_models import point_cloud_problem


class BadObservation(ValueError):
    """The observation cannot be used (NaNs, no depth)."""


class _Controller(LeafSystem):
    """What both controllers share: one ``ServoLogic`` step per period (``rate_hz``, first at
    t = 0) with its ``ServoState`` in the Context, and the outputs ``joint_velocities``
    (7, rad/s), ``error`` (1; NaN before the first step), ``done`` (1) and ``failed`` (1).
    Once done, the state is latched: zero velocity, the inputs no longer read. A subclass
    declares its inputs and forms the residual from them (``_residuals``)."""

    def __init__(self, config: ServoConfig, logic: ServoLogic | None = None,
                 initial: ServoState | None = None):
        super().__init__()
        self._logic = logic or ServoLogic(config)
        self._state = self.DeclareAbstractState(AbstractValue.Make(initial or ServoState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.rate_hz, 0.0, self._update)
        outputs = {"joint_velocities": (NUM_JOINTS, lambda s: s.command),
                   "error": (1, lambda s: [s.error]),
                   "done": (1, lambda s: [float(s.done)]),
                   "failed": (1, lambda s: [float(s.failed)])}
        for name, (size, value) in outputs.items():
            self.DeclareVectorOutputPort(
                name, size, self._output(value),
                prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def state(self, context) -> ServoState:
        return context.get_abstract_state(int(self._state)).get_value()

    @property
    def controlled_joints(self) -> np.ndarray:
        """The joints this controller moves (0-based, s0..w2)."""
        return self._logic.joints

    def _output(self, value):
        def calc(context, output):
            output.SetFromVector(value(self.state(context)))

        return calc

    def _update(self, context, state):
        current = self.state(context)
        if current.done:
            return  # latched: the state (and its zero command) stays as it is
        state.get_mutable_abstract_state(int(self._state)).set_value(self._next(context, current))

    def _next(self, context, current: ServoState) -> ServoState:
        try:
            return self._logic.step(current, self._residuals(context))
        except BadObservation as e:
            return self._logic.stop(current, f"bad observation: {e}", failed=True)

    def _residuals(self, context):
        raise NotImplementedError


class PoseController(_Controller):
    """Algorithm 1 in pose space. Inputs ``poses`` and ``goal_poses``: (K, 3, 4) arrays in
    the camera frame, from a ``PoseEncoder`` (the goal's from a goal point cloud), a
    ``TruePoses`` source (the oracle) or any other source. ``transition`` predicts them one
    period ahead (``LearnedTransition``, ``KinematicTransition``). ``logic``: the step
    (default ``ServoLogic``; ``PoseMPC`` passes ``MPCLogic``)."""

    def __init__(self, transition, config: ServoConfig, logic: ServoLogic | None = None,
                 image_shape=None, kinematics=None):
        own_moves = initial = None
        if config.own_moves.enabled:
            if image_shape is None:
                raise ValueError("servo own_moves reads the model image: give the "
                                 "PoseController its image_shape (H, W), or servo with "
                                 "own_moves.enabled=false.")
            own_moves = OwnMovesLogic(config.own_moves, config.controlled_joints,
                                      config.u_max, config.rate_hz)
            if config.own_moves.first:  # the finisher alone, from where the arm starts
                initial = ServoState(own_moves=own_moves.start(int(np.prod(image_shape))),
                                     reason="pose step: skipped (own_moves.first)")
        super().__init__(config, logic, initial)
        self._own_moves = own_moves
        # Keep-out boxes hold during the finisher's moves too: the arm's kinematics
        # (a KinematicTransition) predicts the links from the poses where it started.
        self._boxes = np.asarray(config.keepout_boxes, float).reshape(-1, 6)
        self._margin = config.mpc.keepout_margin
        if own_moves is not None and len(self._boxes) and kinematics is None:
            raise ValueError("servo own_moves with keep-out boxes needs the arm's kinematics "
                             "(kinematics=KinematicTransition(plant, dt)) to keep its moves "
                             "out of them.")
        self._kinematics = kinematics
        self._transition = transition
        self._shape = (transition.num_poses, 3, 4)
        blank = AbstractValue.Make(np.zeros(self._shape))
        self._poses = self.DeclareAbstractInputPort("poses", blank)
        self._goal = self.DeclareAbstractInputPort("goal_poses", blank)
        # The finisher (config.own_moves) reads the model image and the goal image itself.
        if own_moves is not None:
            cloud = AbstractValue.Make(np.zeros((3, *image_shape), np.float32))
            self._cloud = self.DeclareAbstractInputPort("point_cloud", cloud)
            self._goal_cloud = self.DeclareAbstractInputPort("goal_point_cloud", cloud)
            self._pixels = int(np.prod(image_shape))

    def _next(self, context, current: ServoState) -> ServoState:
        """The pose step until it hands over (``ServoLogic.hands_over``), the finisher's
        small moves from there (``own_moves``)."""
        if current.own_moves is None:
            new = super()._next(context, current)
            if self._own_moves is None or not ServoLogic.hands_over(new):
                return new
            current = dataclasses.replace(new, done=False, failed=False,
                                          reason=f"pose step: {new.reason}",
                                          own_moves=self._own_moves.start(self._pixels))
        def images():  # read (and rendered) only in the periods that take an image
            clouds = [port.Eval(context) for port in (self._cloud, self._goal_cloud)]
            problem = next(filter(None, map(point_cloud_problem, clouds)), "")
            if problem:
                raise BadObservation(problem)
            return clouds[0][2].ravel(), clouds[1][2].ravel()

        own = current.own_moves
        if len(self._boxes) and own.poses is None:  # where the finisher started
            own = dataclasses.replace(own, poses=np.asarray(self._poses.Eval(context), float))
        try:
            own, u, done, reason = self._own_moves.step(own, images, self._clear_of_boxes(own))
        except BadObservation as e:
            return self._logic.stop(current, f"bad observation: {e}", failed=True)
        command = np.zeros(NUM_JOINTS)
        command[self._logic.joints] = u
        new = dataclasses.replace(current, own_moves=own, command=command)
        if done:
            return self._logic.stop(new, f"{current.reason.split('; ')[0]}; {reason}")
        return new

    def _clear_of_boxes(self, own):
        """The finisher's keep-out check: offsets (B, J) from where it started -> (B,) True
        where no link's predicted origin comes within the margin of a box; None (all
        clear) without boxes."""
        if not len(self._boxes):
            return None
        links = own.poses[-NUM_JOINTS:]

        def clear(offsets):
            angles = np.zeros((len(offsets), NUM_JOINTS))
            angles[:, self._logic.joints] = offsets
            moved = self._kinematics.turn_batch(np.repeat(links[None], len(offsets), 0), angles)
            return (box_depth(moved[..., 3], self._boxes, self._margin) <= 0).all(axis=(1, 2))

        return clear

    def _residuals(self, context):
        poses, goal = self._inputs(context)
        return self._transition.residuals(poses, goal, self._logic.joints)

    def _inputs(self, context) -> tuple:
        """The poses and goal poses, checked."""
        poses, goal = self._poses.Eval(context), self._goal.Eval(context)
        for name, value in (("poses", poses), ("goal_poses", goal)):
            if np.shape(value) != self._shape:
                raise ValueError(f"{type(self).__name__} input {name} has shape {np.shape(value)}, "
                                 f"but its transition works on {self._shape}: connect the "
                                 "pose source of the same model.")
            if not np.all(np.isfinite(value)):
                raise BadObservation(f"{name} hold NaN or infinite values (a PoseEncoder "
                                     "gives NaN for a point cloud with NaN, infinity or no "
                                     "depth)")
        return poses, goal


class PoseMPC(PoseController):
    """The receding-horizon planner as a controller: ``PoseController``'s ports (inputs
    ``poses`` and ``goal_poses``, (K, 3, 4) in the camera frame; outputs
    ``joint_velocities`` (7), ``error``, ``done``, ``failed``) and stop rules, with
    ``MPCLogic``'s command. ``transition`` needs ``rollout`` (``LearnedTransition``,
    ``KinematicTransition``)."""

    def __init__(self, transition, config: ServoConfig, image_shape=None, kinematics=None):
        if not hasattr(transition, "rollout"):
            raise TypeError(f"PoseMPC plans by rolling its transition forward: "
                            f"{type(transition).__name__} has no rollout(poses, "
                            "controls); use a LearnedTransition or KinematicTransition.")
        super().__init__(transition, config, MPCLogic(config, transition), image_shape,
                         kinematics)

    def _residuals(self, context):
        poses, goal = self._inputs(context)
        residuals = self._transition.residuals(poses, goal, self._logic.joints)
        return PoseProblem(residuals, np.asarray(poses, float), np.asarray(goal, float))


class PointSpaceController(_Controller):
    """Algorithm 1 in point space, for the SE3-Net and flow-net baselines (``model``: a
    ``PointSpaceModel``). Inputs ``point_cloud`` ((3, H, W), metres), ``joint_angles`` (7;
    +JA nets only), and the station's ground truth for the data association:
    ``part_image`` ((H, W) part ids), ``link_poses`` ((7, 4, 4), in the camera frame) and
    ``goal_link_poses`` (the same at the goal)."""

    def __init__(self, model, config: ServoConfig):
        super().__init__(config)
        self._model = model
        h, w = model.image_shape
        link_poses = AbstractValue.Make(np.zeros((NUM_JOINTS, 4, 4)))
        self._cloud = self.DeclareAbstractInputPort(
            "point_cloud", AbstractValue.Make(np.zeros((3, h, w), np.float32)))
        self._q = self.DeclareVectorInputPort("joint_angles", NUM_JOINTS) \
            if model.joint_angles else None
        self._parts = self.DeclareAbstractInputPort(
            "part_image", AbstractValue.Make(np.zeros((h, w), np.uint8)))
        self._link_poses = self.DeclareAbstractInputPort("link_poses", link_poses)
        self._goal = self.DeclareAbstractInputPort("goal_link_poses", link_poses)

    def _residuals(self, context):
        points = self._cloud.Eval(context)
        problem = point_cloud_problem(points)
        if problem:
            raise BadObservation(problem)
        q = None if self._q is None else self._q.Eval(context)
        return self._model.residuals(points, self._parts.Eval(context),
                                     self._link_poses.Eval(context),
                                     self._goal.Eval(context), q, self._logic.joints)
