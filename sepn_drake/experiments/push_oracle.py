"""The push oracle: a sampling planner on the true poses with the plant itself as the
model, an upper bound on what a learned model's planner could do (however slow).

Before each push it draws candidate pushes (``PushPrimitive``: direction, contact offset,
finger pair's angle, distance) by the cross-entropy method around the scripted push
(``control.push_scripted.straight_push_planner``), evaluates each by simulating a copy of
the plant (a plant-only diagram: the station's plant, contact and command path without the
camera, with the clean station's settings) from the current true state, and executes the
one that leaves the box nearest its goal (``cost``: position error in m + 0.1 x angle error
in rad). It replans after every push, and stops within tolerance or when no candidate
improves on staying put.

Each candidate's simulation starts with the hand at the push's pre-contact point (the arm
put there by the follower's own kinematics, at rest): the approach through free space does
not touch the box, so it is left out; the push, the retreat and the box's settling are
simulated. At most ``OracleSettings.samples x iterations`` (20) simulations a push.

The search looks one push ahead (greedy): a push that leaves the box nearest its goal may
leave it where the arm cannot reach the next one (beyond the table's far edge, say), so
the oracle bounds what one-push planning on a perfect model does, not every planner.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from ..config import StationConfig
from ..control.push_scripted import (
    ANGLE_TOLERANCE,
    POSITION_TOLERANCE,
    PushController,
    PushPrimitive,
    PushState,
    close_push_loop,
    straight_push_planner,
)
from ..sim import object_scene
from ..sim.camera import configured_camera_pose
from ..sim.object_scene import in_view, planar_error
from ..sim.station import (
    LinkPosesInCamera,
    _add_arm,
    _add_command_path,
    arm_instance,
    arm_limits,
    joint_limits,
    station_plant,
)

ANGLE_WEIGHT = 0.1  # m of cost per radian of angle error
LOST_COST = 1.0     # the cost of a candidate that loses the box (off the table, out of view)


def cost(X_WO, X_goal) -> float:
    """The planner's cost of a box pose: position error (m) + 0.1 x angle error (rad)."""
    distance, angle = planar_error(X_WO, X_goal)
    return distance + ANGLE_WEIGHT * angle


@dataclasses.dataclass
class OracleSettings:
    """The cross-entropy search over pushes."""

    samples: int = 10           # candidates per iteration (the first holds the scripted one)
    iterations: int = 2
    elite: int = 3              # the best this many set the next iteration's distribution
    seed: int = 0
    # The first iteration's spread about the scripted push: the direction's angle (rad),
    # the contact offset (-1..1), the finger pair's angle (rad), the distance (x the
    # distance to the goal).
    spread: tuple = (0.4, 0.5, 0.4, 0.4)
    model_time_limit: float = 8.0  # s of simulated time a candidate may take
    position_tolerance: float = 0.75 * POSITION_TOLERANCE
    angle_tolerance: float = 0.75 * ANGLE_TOLERANCE


class PlantModel:
    """The plant-only diagram the oracle simulates: the station's plant (arm, table, box)
    and command path (the velocity integrator), the box's pose in the camera frame from the
    plant's body poses, and a ``PushController`` executing one push. No camera, no noise."""

    def __init__(self, config: StationConfig):
        config = dataclasses.replace(config, noise=dataclasses.replace(config.noise,
                                                                       enabled=False))
        self.config = config
        self.X_WC = configured_camera_pose(config.camera)
        inner = DiagramBuilder()
        # The station's own builders (sim.station): the same plant and command dynamics,
        # and the station's port names.
        plant, _, instance = _add_arm(inner, config)
        _add_command_path(inner, config, plant, instance, 0)
        camera = inner.AddSystem(ConstantValueSource(AbstractValue.Make(
            RigidTransform(self.X_WC))))
        pose = inner.AddSystem(LinkPosesInCamera(
            [object_scene.object_body(plant).index()], "pose_in_camera", single=True))
        inner.Connect(plant.get_body_poses_output_port(), pose.GetInputPort("body_poses"))
        inner.Connect(camera.get_output_port(), pose.GetInputPort("camera_pose"))
        inner.ExportOutput(pose.get_output_port(), "object.pose_in_camera")
        self.plant, self.instance = plant, instance
        self.limits = arm_limits(plant, instance)
        self.station = inner.Build()
        self.station.set_name("plant_model")
        self.integrator = self.station.GetSubsystemByName("velocity_integrator")
        builder = DiagramBuilder()
        builder.AddSystem(self.station)
        self.controller = builder.AddSystem(PushController(
            plant, instance, self.limits, config.object, lambda *_: None, self.X_WC,
            config.camera.fps))
        close_push_loop(builder, self.station, self.controller)
        self.diagram = builder.Build()
        self.executor = self.controller.executor
        self.follower = self.executor.follower
        self.time_limit = 8.0

    def simulate(self, q, X_WO, X_goal, primitive: PushPrimitive) -> np.ndarray | None:
        """The box's pose (4x4) after ``primitive`` from the box at X_WO (at rest), the
        hand brought to the push's pre-contact point by the follower's kinematics, then
        pushing and backing off in the simulated plant; None where the follower does not
        reach the pre-contact point (as the executor would refuse the push)."""
        waypoints, R = self.executor.waypoints(primitive, X_WO, self.follower.hand_pose(q))
        q_pre, left = self.follower.reach(q, waypoints[:2], R, tolerance=0.002)
        if left > self.executor.settings.reach_tolerance:
            return None
        context = self.diagram.CreateDefaultContext()
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(plant_context, self.instance, q_pre)
        object_scene.set_object_pose(self.plant, plant_context, X_WO)
        self.integrator.set_positions(self.integrator.GetMyMutableContextFromRoot(context),
                                      q_pre)
        controller_context = self.controller.GetMyMutableContextFromRoot(context)
        self.controller.set_goal(controller_context, X_goal)
        # The executor's state at the pre-contact point: it starts the push at once.
        self.controller.set_state(controller_context, PushState(
            phase="descend", primitive=primitive, waypoints=waypoints, R_target=R,
            pushes=1))
        simulator = Simulator(self.diagram, context)
        simulator.Initialize()
        t = 0.0
        while t < self.time_limit:
            t += 0.2
            simulator.AdvanceTo(t)
            if self.controller.state(controller_context).phase not in ("descend", "push",
                                                                       "retreat"):
                break
        simulator.AdvanceTo(t + 0.2)  # the box comes to rest
        return object_scene.object_pose_in_world(self.plant, plant_context)


class OraclePlanner:
    """The cross-entropy planner over pushes (module docstring), a ``Planner`` for a
    ``PushController``. ``evaluations``: how many candidate simulations each plan took."""

    def __init__(self, config: StationConfig, settings: OracleSettings | None = None):
        self.settings = settings or OracleSettings()
        self.config = config
        self.model = PlantModel(config)
        self.model.time_limit = self.settings.model_time_limit
        self.rng = np.random.default_rng(self.settings.seed)
        self.scripted = straight_push_planner(self.settings.position_tolerance,
                                              self.settings.angle_tolerance,
                                              reachable=self.model.executor.reachable_push)
        self.evaluations: list[int] = []
        self.costs: list[tuple[float, float]] = []  # (before, predicted after) per push

    def candidate_cost(self, q, X_WO, X_goal, primitive) -> float:
        """The cost the model predicts after ``primitive`` (inf where the arm cannot reach
        it, ``LOST_COST`` where it loses the box)."""
        X = self.model.simulate(q, X_WO, X_goal, primitive)
        if X is None:
            return np.inf
        obj = self.config.object
        on_table = (abs(X[0, 3] - obj.table.center[0]) < 0.5 * obj.table.size[0]
                    and abs(X[1, 3] - obj.table.center[1]) < 0.5 * obj.table.size[1]
                    and X[2, 2] > np.cos(np.radians(20.0)))
        if not (on_table and in_view(self.config, X)):
            return LOST_COST
        return cost(X, X_goal)

    def __call__(self, X_WO, X_goal, q, pushes) -> PushPrimitive | None:
        s = self.settings
        scripted = self.scripted(X_WO, X_goal, q, pushes)
        if scripted is None:
            return None  # within tolerance
        tried = []  # (cost, primitive, parameters)
        for primitive in scripted:  # the scripted pushes, in the first iteration
            tried.append((self.candidate_cost(q, X_WO, X_goal, primitive), primitive,
                          _parameters(primitive)))
            if len(tried) >= max(1, s.samples // 3):
                break
        reachable = [t for t in tried if np.isfinite(t[0])] or tried
        mean = reachable[0][2]
        goal_distance = float(np.linalg.norm(X_goal[:2, 3] - X_WO[:2, 3]))
        spread = np.array([s.spread[0], s.spread[1], s.spread[2],
                           s.spread[3] * max(goal_distance, 0.02)])
        for iteration in range(s.iterations):
            count = s.samples - (len(tried) if iteration == 0 else 0)
            for x in mean + spread * self.rng.standard_normal((count, 4)):
                primitive = _primitive(x)
                tried.append((self.candidate_cost(q, X_WO, X_goal, primitive), primitive,
                              _parameters(primitive)))
            ranked = sorted(tried, key=lambda c: c[0])
            elite = np.array([x for c, _, x in ranked[:s.elite] if np.isfinite(c)])
            if len(elite):
                # The angles about the best one's, so that their mean is not the far side.
                for k in (0, 2):
                    elite[:, k] = elite[0, k] + _wrap(elite[:, k] - elite[0, k])
                mean, spread = elite.mean(0), np.maximum(elite.std(0), 0.1 * spread)
            else:  # the arm reached none: any direction next
                spread = spread * np.array([np.pi / s.spread[0], 1.0, np.pi / s.spread[2],
                                            1.0])
        self.evaluations.append(len(tried))
        best_cost, best, _ = min(tried, key=lambda c: c[0])
        now = cost(X_WO, X_goal)
        self.costs.append((now, best_cost))
        if best_cost >= now:
            return None  # no candidate improves on staying put
        return best


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _parameters(primitive: PushPrimitive) -> np.ndarray:
    """A push as the search's parameters: [direction angle, offset, finger pair angle,
    distance]."""
    d = primitive.direction
    a = primitive.across if primitive.across is not None else (-d[1], d[0])
    return np.array([np.arctan2(d[1], d[0]), primitive.offset, np.arctan2(a[1], a[0]),
                     primitive.distance])


def _primitive(x) -> PushPrimitive:
    """[direction angle, offset, finger pair angle, distance] -> a push (offset and
    distance clipped to what a push can be)."""
    angle, offset, across, distance = (float(v) for v in x)
    return PushPrimitive(direction=(np.cos(angle), np.sin(angle)),
                         offset=float(np.clip(offset, -1.0, 1.0)),
                         distance=float(np.clip(distance, 0.01, 0.2)),
                         across=(np.cos(across), np.sin(across)))


def oracle_controller(config: StationConfig, station, settings: OracleSettings | None = None):
    """The oracle as a ``PushController`` (its ports) for ``experiments.push_loop``; its
    planner is the controller's ``planner`` (the run records its evaluations)."""
    plant = station_plant(station)
    X_WC = configured_camera_pose(config.camera)
    planner = OraclePlanner(config, settings)
    controller = PushController(plant, arm_instance(plant), joint_limits(station),
                                config.object, planner, X_WC, config.camera.fps)
    controller.planner = planner
    return controller
