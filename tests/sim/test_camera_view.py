"""The camera: scaled intrinsics, and a view framed tightly on the data distribution."""

import copy

import numpy as np
import pytest

from sepn_drake.data.sampling import sample_configurations
from sepn_drake.sim.camera import CameraGeometry
from sepn_drake.sim.ground_truth import NUM_PARTS
from sepn_drake.sim.station import (
    MIN_LINK_PIXELS,
    PART_NAMES,
    joint_limits,
    link_pixel_counts,
)


@pytest.mark.parametrize("height,width", [(60, 80), (240, 320), (480, 640)])
def test_intrinsics_scale_with_resolution(sim_config, height, width):
    camera = copy.deepcopy(sim_config.camera)  # the fixture is shared by the session
    camera.height, camera.width = height, width
    camera.sensor_height = camera.sensor_width = 0  # one ray a pixel at every size
    geometry = CameraGeometry.from_config(camera)
    K = geometry.model
    assert geometry.sensor == K and geometry.factor == 1
    s = width / 640
    assert K.fx == pytest.approx(589.366 * s) and K.fy == pytest.approx(589.366 * s)
    assert K.cx == pytest.approx((320.5 + 0.5) * s - 0.5)
    assert K.cy == pytest.approx((240.5 + 0.5) * s - 0.5)
    assert (K.width, K.height) == (width, height)
    assert sim_config.camera.width == 80 and sim_config.camera.height == 60


def test_the_rendering_camera_has_the_geometrys_sensor_intrinsics(station, sim_config):
    """The station's RgbdSensor renders with exactly CameraGeometry's sensor intrinsics, and
    the model's image is the sensor's resized by the integer factor."""
    geometry = CameraGeometry.from_config(sim_config.camera)
    assert (geometry.sensor.width, geometry.sensor.height) == (320, 240)
    assert (geometry.model.width, geometry.model.height) == (80, 60)
    assert geometry.factor == 4
    rendered = station.GetSubsystemByName("camera").default_depth_render_camera().core() \
        .intrinsics()
    assert (rendered.width(), rendered.height()) == (geometry.sensor.width,
                                                    geometry.sensor.height)
    assert (rendered.focal_x(), rendered.focal_y()) == (geometry.sensor.fx, geometry.sensor.fy)
    assert (rendered.center_x(), rendered.center_y()) == (geometry.sensor.cx,
                                                         geometry.sensor.cy)


def test_every_link_visible_at_60x80(station, sim_config, rng):
    lower, upper = joint_limits(station)
    samples = sample_configurations(sim_config.sampling, lower, upper, 100, rng)
    context = station.CreateDefaultContext()
    counts = np.array([link_pixel_counts(station, context, q) for q in samples])
    assert counts.shape == (len(samples), NUM_PARTS)
    visible = (counts >= MIN_LINK_PIXELS).mean(axis=0)
    share = counts.sum(axis=1) / (sim_config.camera.height * sim_config.camera.width)
    print("visible fraction per link:", dict(zip(PART_NAMES, visible.round(2))))
    print("mean pixels per link:", dict(zip(PART_NAMES, counts.mean(axis=0).round(1))))
    print(f"arm share: mean {share.mean():.3f}, min {share.min():.3f}")
    assert np.all(visible >= 0.8), dict(zip(PART_NAMES, visible))
    assert share.mean() >= 0.15
