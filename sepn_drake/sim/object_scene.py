"""The movable object: a box on a table, a free body in the arm's plant.

With ``object:`` in the station's YAML (``ObjectConfig``) the plant holds, beside Baxter:

* a table welded to the world, with collision geometry;
* the box, a free body under gravity with collision geometry, resting on the table;
* collision geometry for the right arm's links and gripper: the convex hulls of their
  visual meshes. Baxter's own geometries never collide with each other (the arm is
  position-controlled; only its contacts with the table and the box matter).

Contact is the plant's own (discrete SAP, point contact). Nothing here exists without an
``object:`` key: the arm-only station is built exactly as before.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    Box,
    CollisionFilterDeclaration,
    Convex,
    Mesh,
    ProximityProperties,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import CoulombFriction
from pydrake.multibody.tree import SpatialInertia

from ..config import ObjectConfig, StationConfig
from .camera import CameraGeometry, configured_camera_pose, project
from .se3 import inverse

OBJECT_NAME = "object"  # its model instance and body
OBJECT_COLOR = np.array([0.85, 0.45, 0.1, 1.0])
TABLE_COLOR = np.array([0.55, 0.4, 0.25, 1.0])
# Placed this far above the table top, the box settles onto it in the first steps instead
# of starting in contact (a point-contact solver's touching pair may read as overlap).
DROP_HEIGHT = 0.0005


# Contact: the box and the table are compliant hydroelastic (measured: with point contact
# alone a resting box sank 9 mm, crept ~0.3 mm and turned up to 0.5 degrees a frame); the
# arm's hulls meet the box by point contact.
HYDROELASTIC_MODULUS = 5e6   # Pa
RESOLUTION_HINT = 0.02       # m
DISSIPATION = 3.0            # s/m, Hunt-Crossley
POINT_STIFFNESS = 2e4        # N/m, the arm's point contacts


def _properties(mu: float, compliant: bool) -> ProximityProperties:
    props = ProximityProperties()
    AddContactMaterial(DISSIPATION, POINT_STIFFNESS,
                       CoulombFriction(static_friction=mu, dynamic_friction=mu), props)
    if compliant:
        AddCompliantHydroelasticProperties(RESOLUTION_HINT, HYDROELASTIC_MODULUS, props)
    return props


def add_to_plant(plant, scene_graph, config: ObjectConfig, arm_bodies,
                 floor_z: float | None = None) -> None:
    """Before ``Finalize``: the table, the box, the arm's collision hulls, and where the
    room has a floor (``floor_z``) its collision box, so a box pushed off the table lands
    (out of view) instead of falling for ever."""
    table = config.table
    top = np.array([table.center[0], table.center[1], table.top_z - 0.5 * table.thickness])
    table_box = Box(table.size[0], table.size[1], table.thickness)
    world = plant.world_body()
    plant.RegisterVisualGeometry(world, RigidTransform(top), table_box, "table", TABLE_COLOR)
    plant.RegisterCollisionGeometry(world, RigidTransform(top), table_box, "table",
                                    _properties(table.friction, compliant=True))

    if floor_z is not None:
        plant.RegisterCollisionGeometry(world, RigidTransform([0.5, 0.0, floor_z - 0.05]),
                                        Box(12.0, 12.0, 0.1), "floor",
                                        _properties(table.friction, compliant=True))
    instance = plant.AddModelInstance(OBJECT_NAME)
    lx, ly, lz = config.size
    body = plant.AddRigidBody(OBJECT_NAME, instance,
                              SpatialInertia.SolidBoxWithMass(config.mass, lx, ly, lz))
    shape = Box(lx, ly, lz)
    plant.RegisterVisualGeometry(body, RigidTransform(), shape, OBJECT_NAME, OBJECT_COLOR)
    plant.RegisterCollisionGeometry(body, RigidTransform(), shape, OBJECT_NAME,
                                    _properties(config.friction, compliant=True))

    inspector = scene_graph.model_inspector()
    for arm_body in arm_bodies:
        for k, gid in enumerate(plant.GetVisualGeometriesForBody(arm_body)):
            visual = inspector.GetShape(gid)
            hull = Convex(visual.source().path(), visual.scale3()) if isinstance(visual, Mesh) \
                else visual
            plant.RegisterCollisionGeometry(
                arm_body, inspector.GetPoseInFrame(gid), hull,
                f"{arm_body.name()}_hull_{k}", _properties(config.friction, compliant=False))
    plant.SetDefaultFloatingBaseBodyPose(body, rest_pose(config, config.region_center, 0.0))


def filter_arm_collisions(plant, scene_graph, arm_instance) -> None:
    """After ``Finalize``: no contact among Baxter's own geometries."""
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(arm_instance)]
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(plant.CollectRegisteredGeometries(bodies)))


def rest_pose(config: ObjectConfig, xy, yaw: float) -> RigidTransform:
    """The box's pose resting on the table at ``xy`` (world, m) turned ``yaw`` (rad)."""
    z = config.table.top_z + 0.5 * config.size[2] + DROP_HEIGHT
    return RigidTransform(RollPitchYaw(0.0, 0.0, float(yaw)), [float(xy[0]), float(xy[1]), z])


def sample_placement(config: ObjectConfig, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A placement (xy, yaw) drawn uniformly from the configured region and yaw range."""
    xy = np.asarray(config.region_center) + rng.uniform(-1, 1, 2) * np.asarray(
        config.region_half_range)
    return xy, float(rng.uniform(*config.yaw_range))


def object_body(plant):
    return plant.GetBodyByName(OBJECT_NAME)


def has_object(plant) -> bool:
    return plant.HasBodyNamed(OBJECT_NAME)


def set_object_pose(plant, plant_context, X_WO) -> None:
    """Puts the box at ``X_WO`` (RigidTransform or 4x4), at rest."""
    body = object_body(plant)
    X = X_WO if isinstance(X_WO, RigidTransform) else RigidTransform(np.asarray(X_WO))
    plant.SetFreeBodyPose(plant_context, body, X)
    plant.SetFreeBodySpatialVelocity(plant_context, body,
                                     SpatialVelocity(np.zeros(3), np.zeros(3)))


def object_pose_in_world(plant, plant_context) -> np.ndarray:
    return object_body(plant).EvalPoseInWorld(plant_context).GetAsMatrix4()


def arm_contacts(plant, query_object, arm_instance) -> list[str]:
    """Names of the non-arm geometries (table, box) some arm geometry overlaps now."""
    inspector = query_object.inspector()
    arm = {g.get_value() for b in plant.GetBodyIndices(arm_instance)
           for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))}
    hits = []
    for pair in query_object.ComputePointPairPenetration():
        a, b = pair.id_A.get_value(), pair.id_B.get_value()
        if (a in arm) != (b in arm):
            other = pair.id_B if a in arm else pair.id_A
            hits.append(inspector.GetName(other).split("::")[-1])  # less its model's scope
    return hits


def box_corners(config: ObjectConfig, X_WO) -> np.ndarray:
    """(8, 3) corners of the box at pose X_WO (4x4), world frame."""
    half = 0.5 * np.asarray(config.size)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    X = np.asarray(X_WO)
    return (signs * half) @ X[:3, :3].T + X[:3, 3]


def in_view(config: StationConfig, X_WO, margin_px: float = 0.0) -> bool:
    """Whether every corner of the box at X_WO projects inside the model's image."""
    K = CameraGeometry.from_config(config.camera).model
    X_CW = inverse(configured_camera_pose(config.camera))
    p_C = box_corners(config.object, X_WO) @ X_CW[:3, :3].T + X_CW[:3, 3]
    col, row = project(p_C.T, K)
    return bool(np.all(p_C[:, 2] > 0) and np.all(col >= margin_px)
                and np.all(col <= K.width - 1 - margin_px) and np.all(row >= margin_px)
                and np.all(row <= K.height - 1 - margin_px))


def region_placements(config: ObjectConfig) -> list[np.ndarray]:
    """The extreme placements of the region: its corners at both ends of the yaw range."""
    c, h = np.asarray(config.region_center), np.asarray(config.region_half_range)
    return [rest_pose(config, c + np.array([sx, sy]) * h, yaw).GetAsMatrix4()
            for sx in (-1, 1) for sy in (-1, 1) for yaw in config.yaw_range]




def yaw_of(X) -> float:
    X = np.asarray(X)
    return float(np.arctan2(X[1, 0], X[0, 0]))


def planar_error(X_a, X_b) -> tuple[float, float]:
    """(distance in m, angle in rad) between two box poses: centre distance and the
    rotation angle between them."""
    A, B = np.asarray(X_a), np.asarray(X_b)
    R = RotationMatrix(A[:3, :3].T @ B[:3, :3])
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), float(
        np.abs(R.ToAngleAxis().angle()))


# Pushes: the gripper's fingertips (the ``right_gripper`` frame, fingers pointing down) meet
# the box's side this high above the table, from this far off it.
PUSH_HEIGHT = 0.035
PUSH_CLEARANCE = 0.045
APPROACH_HEIGHT = 0.1  # the approach comes down onto the pre-contact point from this high


def push_waypoints(config: ObjectConfig, X_WO, direction, offset: float = 0.0,
                   distance: float = 0.1) -> np.ndarray:
    """(3, 3) world points of a push of the box at X_WO along ``direction`` (world x, y):
    above the pre-contact point, the pre-contact point, and the push's end, ``distance``
    past the contact.

    The gripper meets the side whose outward normal faces most against the direction, on
    the line through the box's centre along it, moved ``offset`` (-1..1, of the side's half
    length) along the side: off-centre pushes turn the box."""
    d = np.asarray(direction, float)[:2]
    d = d / max(np.linalg.norm(d), 1e-12)
    X = np.asarray(X_WO, float)
    R = X[:2, :2]  # the box's yaw (it rests flat)
    half = 0.5 * np.asarray(config.size[:2], float)
    local = R.T @ d  # the direction in the box's frame
    axis = int(np.argmax(np.abs(local)))
    # Where the line through the centre along -d leaves the box: the contact side.
    t = half[axis] / abs(local[axis])
    contact_local = -local * t
    other = 1 - axis
    side = np.zeros(2)
    side[other] = 1.0
    contact_local = contact_local + side * float(np.clip(offset, -1, 1)) * 0.6 * half[other]
    contact_local[other] = np.clip(contact_local[other], -half[other], half[other])
    contact = X[:2, 3] + R @ contact_local
    z = config.table.top_z + PUSH_HEIGHT
    pre = np.array([*(contact - d * PUSH_CLEARANCE), z])
    above = pre + np.array([0.0, 0.0, APPROACH_HEIGHT])
    end = np.array([*(contact + d * distance), z])
    return np.stack([above, pre, end])


def symmetric_turns(config: ObjectConfig) -> int:
    """How many turns about its up axis map the box onto itself: 4 for a square footprint,
    else 2."""
    return 4 if abs(config.size[0] - config.size[1]) < 1e-9 else 2


def canonical_pose(X, turns: int, reference=(1.0, 0.0, 0.0)) -> np.ndarray:
    """The box pose X (4x4 or 3x4) among its ``turns`` symmetric equivalents (turned about
    its own z, the up axis while it rests) whose x axis lies nearest ``reference`` (a
    direction in X's frame of reference): what its image can tell, a label a network can
    learn (a square box's yaw is otherwise defined only modulo 90 degrees)."""
    X = np.array(X, float, copy=True)
    candidates = X[:3, :3] @ symmetric_turns_about_z(turns)
    X[:3, :3] = candidates[int(np.argmax(candidates[:, :, 0] @ np.asarray(reference, float)))]
    return X


def symmetric_turns_about_z(turns: int) -> np.ndarray:
    """(turns, 3, 3): the rotations by k / turns of a full turn about z, k = 0, 1, ..."""
    a = 2 * np.pi * np.arange(turns) / turns
    c, s, z, o = np.cos(a), np.sin(a), np.zeros(turns), np.ones(turns)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], 1)
