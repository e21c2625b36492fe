"""The camera: scaled intrinsics, and a view framed tightly on the data distribution."""

import numpy as np
import pytest

from sepn_drake.data.sampling import sample_configurations
from sepn_drake.sim.camera import scaled_intrinsics
from sepn_drake.sim.ground_truth import NUM_PARTS
from sepn_drake.sim.station import PART_NAMES, joint_limits, set_arm_positions

MIN_LINK_PIXELS = 5  # a link counts as visible with at least this many pixels


@pytest.mark.parametrize("height,width", [(60, 80), (240, 320), (480, 640)])
def test_intrinsics_scale_with_resolution(sim_config, height, width):
    camera = sim_config.camera
    camera.height, camera.width = height, width
    K = scaled_intrinsics(camera)
    s = width / 640
    assert K.fx == pytest.approx(589.366 * s) and K.fy == pytest.approx(589.366 * s)
    assert K.cx == pytest.approx((320.5 + 0.5) * s - 0.5)
    assert K.cy == pytest.approx((240.5 + 0.5) * s - 0.5)
    camera.height, camera.width = 60, 80


def test_every_link_visible_at_60x80(station, sim_config, rng):
    lower, upper = joint_limits(station)
    samples = sample_configurations(sim_config.sampling, lower, upper, 100, rng)
    context = station.CreateDefaultContext()
    counts = []
    for q in samples:
        set_arm_positions(station, context, q)
        parts = station.GetOutputPort("camera.part_image").Eval(context)
        counts.append(np.bincount(parts.ravel(), minlength=NUM_PARTS + 1)[1:])
    counts = np.array(counts)
    visible = (counts >= MIN_LINK_PIXELS).mean(axis=0)
    share = counts.sum(axis=1) / (sim_config.camera.height * sim_config.camera.width)
    print("visible fraction per link:", dict(zip(PART_NAMES, visible.round(2))))
    print("mean pixels per link:", dict(zip(PART_NAMES, counts.mean(axis=0).round(1))))
    print(f"arm share: mean {share.mean():.3f}, min {share.min():.3f}")
    assert np.all(visible >= 0.8), dict(zip(PART_NAMES, visible))
    assert share.mean() >= 0.15
