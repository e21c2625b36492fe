"""The station's plant: Baxter with its right arm PD-actuated and gravity compensated, the
room, and the object scene's table and box when the config has one.

``add_arm`` builds it into a DiagramBuilder (``make_station`` and the push oracle's plant
model both start from it); the rest reads what the station's camera and command paths need
from the plant: the right arm's model instance, link bodies and joint limits, and the
render label -> part id lookup.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import BodyIndex, PdControllerGains
from pydrake.systems.framework import DiagramBuilder

from ..config import RIGHT_ARM_JOINTS, StationConfig
from . import object_scene
from .baxter_model import baxter_urdf
from .ground_truth import NUM_PARTS, OBJECT_PART


def arm_link_bodies(plant, instance):
    """The child bodies of the seven right-arm joints, in order s0..w2."""
    return [plant.GetJointByName(j, instance).child_body() for j in RIGHT_ARM_JOINTS]


def label_to_part_lookup(plant) -> np.ndarray:
    """Lookup table: render label (body index) -> part id.

    A body belongs to the part of the nearest right-arm joint above it in the kinematic
    tree, so the hand, gripper and fingers (welded to the wrist) all map to w2.
    """
    arm_joint_to_part = {}
    parent_joint = {}
    for joint_index in plant.GetJointIndices():
        joint = plant.get_joint(joint_index)
        parent_joint[int(joint.child_body().index())] = joint
        if joint.name() in RIGHT_ARM_JOINTS:
            arm_joint_to_part[int(joint.index())] = RIGHT_ARM_JOINTS.index(joint.name()) + 1
    lookup = np.zeros(plant.num_bodies(), np.uint8)
    for b in range(plant.num_bodies()):
        body = b
        while body in parent_joint:
            joint = parent_joint[body]
            if int(joint.index()) in arm_joint_to_part:
                lookup[b] = arm_joint_to_part[int(joint.index())]
                break
            body = int(joint.parent_body().index())
    if object_scene.has_object(plant):
        lookup[int(object_scene.object_body(plant).index())] = OBJECT_PART
    return lookup


def num_moving_parts(plant) -> int:
    """The part ids above the background: 7 links, 8 with the object."""
    return NUM_PARTS + (1 if object_scene.has_object(plant) else 0)


def _add_room(plant, config: StationConfig) -> None:
    room = config.room
    if not room.include:
        return
    world = plant.world_body()
    grey = np.array([0.6, 0.6, 0.6, 1.0])
    plant.RegisterVisualGeometry(world, RigidTransform([0.5, 0.0, room.floor_z - 0.05]),
                                 Box(12.0, 12.0, 0.1), "floor", grey)
    plant.RegisterVisualGeometry(world, RigidTransform([0.5, room.back_wall_y + 0.05, 1.0]),
                                 Box(12.0, 0.1, 8.0), "back_wall", np.array([0.7, 0.7, 0.65, 1.0]))


def add_arm(builder, config: StationConfig):
    """The plant with Baxter (only the right arm moves, PD-actuated, gravity compensated),
    the room and the config's object scene; returns (plant, scene_graph, arm instance)."""
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=config.arm.time_step,
                             discrete_contact_approximation="sap",
                             **({"contact_model": "hydroelastic_with_fallback"}
                                if config.object is not None else {})), builder)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    (instance,) = Parser(plant).AddModels(str(baxter_urdf(config.model)))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", instance))
    # Perfect gravity compensation: the PD actuators only track the command.
    plant.set_gravity_enabled(instance, False)
    for j, name in enumerate(RIGHT_ARM_JOINTS):
        joint = plant.GetJointByName(name, instance)
        actuator = plant.AddJointActuator(f"{name}_actuator", joint,
                                          effort_limit=float("inf"))
        actuator.set_controller_gains(PdControllerGains(p=config.arm.kp[j],
                                                        d=config.arm.kd[j]))
    _add_room(plant, config)
    if config.object is not None:
        object_scene.add_to_plant(plant, scene_graph, config.object, _arm_part_bodies(plant),
                                  config.room.floor_z if config.room.include else None)
    plant.Finalize()
    if config.object is not None:
        object_scene.filter_arm_collisions(plant, scene_graph, instance)
    return plant, scene_graph, instance


def _arm_part_bodies(plant):
    """The bodies that move with the right arm (part id > 0), before any object exists."""
    part_of = label_to_part_lookup(plant)
    return [plant.get_body(BodyIndex(b)) for b in range(plant.num_bodies()) if part_of[b] > 0]


def arm_kinematics(config: StationConfig):
    """A diagram holding the arm's plant alone (the config's object left out): the
    kinematics that motion planning (IK) needs in an object scene, whose plant also holds
    the box's free body. Keep the diagram; its ``plant`` subsystem is the plant."""
    builder = DiagramBuilder()
    add_arm(builder, dataclasses.replace(config, object=None))
    return builder.Build()


def station_plant(station):
    return station.GetSubsystemByName("plant")


def arm_instance(plant):
    return plant.GetJointByName(RIGHT_ARM_JOINTS[0]).model_instance()


def joint_limits(station) -> tuple[np.ndarray, np.ndarray]:
    plant = station_plant(station)
    return arm_limits(plant, arm_instance(plant))


def arm_limits(plant, instance) -> tuple[np.ndarray, np.ndarray]:
    """The right arm's joint-position limits (the plant's, less any object's free body)."""
    return (plant.GetPositionsFromArray(instance, plant.GetPositionLowerLimits()),
            plant.GetPositionsFromArray(instance, plant.GetPositionUpperLimits()))
