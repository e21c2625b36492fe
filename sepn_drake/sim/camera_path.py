"""The station's camera path: the depth camera (RgbdSensor) at the sensor's resolution,
its depth noise when noise is on, the part image of its labels, the area resize to the
model's images (``camera.*``), and the poses of the right arm's links (and the object) in
the camera frame; and the fixed bodies the camera never sees, which a station may leave
out of its renders.

``add_camera_path`` builds it into a DiagramBuilder around the plant of ``arm.add_arm``;
``jitter_camera`` moves the camera in a Context, ``camera_geometry`` reads the
intrinsics a station was built with.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.value import AbstractValue
from pydrake.geometry import MakeRenderEngineVtk, RenderEngineVtkParams, Role
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageLabel16I, RgbdSensor

from ..config import StationConfig, dump_yaml
from . import object_scene
from .arm import arm_link_bodies, label_to_part_lookup, num_moving_parts, station_plant
from .camera import RENDERER, CameraGeometry, configured_camera_pose, drake_camera_config
from .ground_truth import part_ids_from_labels
from .noise import NoisyDepthImage, jittered_camera_pose
from .resize import AreaResize
from .se3 import from_rigid_transform, inverse

# Camera jitter (in noise sigmas, each direction) under which a body left out of the renders
# (``render_hidden_bodies=False``) must still be hidden.
HIDDEN_JITTER_SIGMAS = 4.0


class LabelToPartImage(LeafSystem):
    """Label image (body indices) -> part ids (0 background, 1..7 right-arm links)."""

    def __init__(self, intrinsics, label_to_part: np.ndarray):
        super().__init__()
        self._lookup = np.asarray(label_to_part, np.uint8)
        self._label = self.DeclareAbstractInputPort(
            "label_image", AbstractValue.Make(ImageLabel16I(intrinsics.width, intrinsics.height)))
        self.DeclareAbstractOutputPort(
            "part_image",
            lambda: AbstractValue.Make(np.zeros((intrinsics.height, intrinsics.width), np.uint8)),
            self._calc)

    def _calc(self, context, output):
        output.set_value(part_ids_from_labels(self._label.Eval(context).data[:, :, 0],
                                              self._lookup))


def jitter_camera(station, station_context, noise_config, rng) -> None:
    """Moves the camera by the noise model's per-trajectory pose jitter (in the Context)."""
    camera = station.GetSubsystemByName("camera")
    camera_context = station.GetMutableSubsystemContext(camera, station_context)
    X = jittered_camera_pose(camera.default_X_PB().GetAsMatrix4(), noise_config, rng)
    camera.SetX_PB(camera_context, RigidTransform(X))


class LinkPosesInCamera(LeafSystem):
    """Poses (n, 4, 4) of bodies (the right-arm links s0..w2) in the camera frame; with
    ``single`` one body's pose (4, 4) (the object's)."""

    def __init__(self, link_body_indices, output_name: str = "link_poses_in_camera",
                 single: bool = False):
        super().__init__()
        self._indices = [int(i) for i in link_body_indices]
        self._single = single
        self._body_poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self._camera_pose = self.DeclareAbstractInputPort(
            "camera_pose", AbstractValue.Make(RigidTransform()))
        shape = (4, 4) if single else (len(self._indices), 4, 4)
        self.DeclareAbstractOutputPort(
            output_name, lambda: AbstractValue.Make(np.zeros(shape)), self._calc)

    def _calc(self, context, output):
        poses = self._body_poses.Eval(context)
        X_CW = inverse(from_rigid_transform(self._camera_pose.Eval(context)))
        value = np.stack([X_CW @ poses[i].GetAsMatrix4() for i in self._indices])
        output.set_value(value[0] if self._single else value)


def _rgbd_sensor(config: StationConfig, geometry: CameraGeometry, scene_graph) -> RgbdSensor:
    c = config.camera
    color_camera, depth_camera = drake_camera_config(c, geometry.sensor).MakeCameras()
    X_WC = RigidTransform(configured_camera_pose(c))
    return RgbdSensor(parent_id=scene_graph.world_frame_id(), X_PB=X_WC,
                      color_camera=color_camera, depth_camera=depth_camera)


def add_camera_path(builder, config: StationConfig, plant, scene_graph, instance,
                     noise_seed: int) -> None:
    """The depth camera at the sensor's resolution (with depth noise when noise is on), its
    part image, the area resize to the model's images, and the links' poses in the camera
    frame."""
    scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL")))
    geometry = CameraGeometry.from_config(config.camera)
    sensor = builder.AddNamedSystem("camera", _rgbd_sensor(config, geometry, scene_graph))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    K_sensor = geometry.sensor
    depth_port = sensor.depth_image_32F_output_port()
    if config.noise.enabled:
        noisy_depth = builder.AddNamedSystem(
            "depth_noise", NoisyDepthImage(K_sensor, config.noise, config.camera.fps,
                                           noise_seed))
        builder.Connect(depth_port, noisy_depth.get_input_port())
        depth_port = noisy_depth.get_output_port()
    builder.ExportOutput(depth_port, "sensor.depth_image")
    builder.ExportOutput(sensor.label_image_output_port(), "sensor.label_image")
    builder.ExportOutput(sensor.body_pose_in_world_output_port(), "camera.pose")

    to_parts = builder.AddNamedSystem("sensor_part_image",
                                      LabelToPartImage(K_sensor, label_to_part_lookup(plant)))
    builder.Connect(sensor.label_image_output_port(), to_parts.get_input_port())
    builder.ExportOutput(to_parts.get_output_port(), "sensor.part_image")

    resize = builder.AddNamedSystem("resize", AreaResize(geometry, num_moving_parts(plant)))
    builder.Connect(depth_port, resize.GetInputPort("depth_image"))
    builder.Connect(to_parts.get_output_port(), resize.GetInputPort("part_image"))
    for name in ("depth_image", "point_cloud_image", "part_image", "part_share",
                 "part_moments"):
        builder.ExportOutput(resize.GetOutputPort(name), f"camera.{name}")

    link_poses = builder.AddNamedSystem(
        "link_poses", LinkPosesInCamera([b.index() for b in arm_link_bodies(plant, instance)]))
    builder.Connect(plant.get_body_poses_output_port(), link_poses.GetInputPort("body_poses"))
    builder.Connect(sensor.body_pose_in_world_output_port(),
                    link_poses.GetInputPort("camera_pose"))
    builder.ExportOutput(link_poses.get_output_port(), "baxter.link_poses_in_camera")
    if object_scene.has_object(plant):
        object_pose = builder.AddNamedSystem("object_pose", LinkPosesInCamera(
            [object_scene.object_body(plant).index()], "pose_in_camera", single=True))
        builder.Connect(plant.get_body_poses_output_port(),
                        object_pose.GetInputPort("body_poses"))
        builder.Connect(sensor.body_pose_in_world_output_port(),
                        object_pose.GetInputPort("camera_pose"))
        builder.ExportOutput(object_pose.get_output_port(), "object.pose_in_camera")


def _visual_geometries(plant, body_index: int):
    return plant.GetVisualGeometriesForBody(plant.get_body(BodyIndex(body_index)))


def _jittered_camera_poses(X_WC: np.ndarray, noise_config) -> list[np.ndarray]:
    """X_WC and X_WC moved by ``HIDDEN_JITTER_SIGMAS`` of the noise model's camera jitter
    along and about each axis, one at a time (as ``noise.jittered_camera_pose`` moves it:
    translation in the world, rotation about the camera)."""
    dp = HIDDEN_JITTER_SIGMAS * noise_config.camera_position_sigma
    da = HIDDEN_JITTER_SIGMAS * noise_config.camera_rotation_sigma
    poses = [np.array(X_WC, float)]
    for axis in np.eye(3):
        for sign in (-1.0, 1.0):
            moved = np.array(X_WC, float)
            moved[:3, 3] += sign * dp * axis
            turned = np.array(X_WC, float)
            turned[:3, :3] = turned[:3, :3] @ RotationMatrix(AngleAxis(sign * da, axis)).matrix()
            poses += [moved, turned]
    return poses


# hidden_fixed_bodies' answers in this process, by the settings they depend on: a sweep
# builds a station per task, and the answer costs 13 label renders.
_HIDDEN_BODIES: dict[tuple, list[int]] = {}


def hidden_fixed_bodies(station, config: StationConfig) -> list[int]:
    """Indices of the bodies that never show in the camera's images: fixed ones (not the
    right arm's) that the other fixed geometry hides, or that lie outside the view, from
    the camera's pose and from every pose in ``_jittered_camera_poses``. The right arm only
    ever hides more, so a render without them is the same, pixel for pixel: Baxter's
    tucked left forearm, wrist and gripper behind the torso, the sonar ring, the head's
    collision shells."""
    key = tuple(dump_yaml(part) for part in (config.model, config.camera, config.room)) + (
        config.noise.camera_position_sigma, config.noise.camera_rotation_sigma) + (
        (dump_yaml(config.object),) if config.object is not None else ())
    if key not in _HIDDEN_BODIES:
        _HIDDEN_BODIES[key] = _find_hidden_fixed_bodies(station, config)
    return list(_HIDDEN_BODIES[key])


def _find_hidden_fixed_bodies(station, config: StationConfig) -> list[int]:
    plant = station_plant(station)
    scene_graph = station.GetSubsystemByName("scene_graph")
    camera = station.GetSubsystemByName("camera")
    context = station.CreateDefaultContext()
    scene_graph_context = scene_graph.GetMyMutableContextFromRoot(context)
    part_of = label_to_part_lookup(plant)
    rendered = [b for b in range(plant.num_bodies()) if _visual_geometries(plant, b)]
    for b in rendered:  # the scene without the arm: what hides a body does not move
        if part_of[b] > 0:
            for g in _visual_geometries(plant, b):
                scene_graph.RemoveRole(scene_graph_context, plant.get_source_id(), g,
                                       Role.kPerception)
    camera_context = camera.GetMyMutableContextFromRoot(context)
    seen = set()
    for X in _jittered_camera_poses(camera.default_X_PB().GetAsMatrix4(), config.noise):
        camera.SetX_PB(camera_context, RigidTransform(X))
        labels = station.GetOutputPort("sensor.label_image").Eval(context).data
        seen |= set(np.unique(labels).tolist())  # render label = body index
    world = int(plant.world_body().index())
    return [b for b in rendered if part_of[b] == 0 and b != world and b not in seen]


def remove_hidden_bodies_from_renders(station, config: StationConfig) -> None:
    """Takes the perception role from the geometry of ``hidden_fixed_bodies`` in the
    station's model, so that the renders of every Context made afterwards leave it out."""
    plant = station_plant(station)
    scene_graph = station.GetSubsystemByName("scene_graph")
    for b in hidden_fixed_bodies(station, config):
        for g in _visual_geometries(plant, b):
            scene_graph.RemoveRole(plant.get_source_id(), g, Role.kPerception)


def camera_geometry(station) -> CameraGeometry:
    """The sensor's and the model image's intrinsics the station was built with (made
    once, in ``make_station``, and held by its resize)."""
    return station.GetSubsystemByName("resize").geometry
