"""Motions: IK targets reached, velocity limits, the in-view box, the configured mix."""

import copy

import numpy as np
import pytest

from sepn_drake.data.motions import MotionGenerator, frame_commands
from sepn_drake.sim.camera import CameraGeometry


@pytest.fixture(scope="module")
def plant(station):
    return station.GetSubsystemByName("plant")


def _generator(config, plant, station):
    camera = station.GetSubsystemByName("camera")
    X_WC = camera.default_X_PB().GetAsMatrix4()
    return MotionGenerator(config, plant, plant.GetVelocityUpperLimits(), X_WC,
                           CameraGeometry.from_config(config.camera).model)


def test_ik_goal_reaches_target_inside_box(sim_config, plant, station, rng):
    gen = _generator(sim_config, plant, station)
    lo, hi = gen.box
    solved = 0
    for _ in range(5):
        q_start = gen.sample_start(rng)
        target = gen.end_effector_position(gen.sample_start(rng))
        goal = gen.solve_ik(q_start, target)
        if goal is None:
            continue
        solved += 1
        assert np.all(goal >= lo - 1e-9) and np.all(goal <= hi + 1e-9)
        assert np.linalg.norm(gen.end_effector_position(goal) - target) < 0.01
        # IK prefers the solution nearest the start, not the sampled configuration.
    assert solved >= 4


def test_whole_arm_motion_is_smooth_and_within_velocity_limits(sim_config, plant, station, rng):
    gen = _generator(sim_config, plant, station)
    vmax = plant.GetVelocityUpperLimits() * sim_config.motions.velocity_limit_fraction
    for _ in range(5):
        q = gen.sample_start(rng)
        motion = gen.whole_arm(q, rng)
        u = frame_commands(motion, 1 / 30)
        assert np.all(np.abs(u) <= np.minimum(vmax, sim_config.motions.whole_arm_speed) + 1e-9)
        np.testing.assert_allclose(q + u.sum(axis=0) / 30, motion.goal, atol=1e-9)
        np.testing.assert_allclose(u[0], 0, atol=0.05)  # starts and ends at rest
        np.testing.assert_allclose(u[-1], 0, atol=0.05)


def test_babbling_stays_in_view_box_at_configured_speeds(sim_config, plant, station, rng):
    gen = _generator(sim_config, plant, station)
    m = sim_config.motions
    lo, hi = gen.box
    vmax = plant.GetVelocityUpperLimits() * m.velocity_limit_fraction
    for _ in range(200):
        q = gen.sample_start(rng)
        motion = gen.babble(q, rng)
        path = motion.position(np.linspace(0, motion.duration, 50))
        assert np.all(path >= lo - 1e-9) and np.all(path <= hi + 1e-9)
        speed = np.abs(motion.peak_velocity)
        idle = np.setdiff1d(np.arange(7), motion.joints)
        assert np.all(speed[idle] == 0)
        cap = np.minimum(m.babble_speed[1] * np.asarray(m.speed_scale), vmax)
        assert np.all(speed <= cap + 1e-9)
        u = frame_commands(motion, 1 / 30)
        assert np.all(np.abs(u) <= speed + 1e-9)


def test_joint_weights_set_how_often_each_joint_is_babbled(sim_config, plant, station, rng):
    gen = _generator(sim_config, plant, station)
    counts = np.zeros(7)
    for _ in range(600):
        counts[gen.babble(gen.sample_start(rng), rng).joints] += 1
    # Default weights give the wrist joints (w0 w1 w2) more motions than the others.
    assert counts[4:].min() > counts[:4].max()

    config = copy.deepcopy(sim_config)
    config.motions.joint_weights = [0, 0, 0, 0, 0, 0, 1.0]
    config.motions.single_joint_fraction = 1.0
    only_w2 = _generator(config, plant, station)
    for _ in range(20):
        assert only_w2.babble(only_w2.sample_start(rng), rng).joints.tolist() == [6]


def test_whole_arm_fraction_sets_the_mix(sim_config, plant, station, rng):
    config = copy.deepcopy(sim_config)
    config.motions.whole_arm_fraction = 0.5
    gen = _generator(config, plant, station)
    kinds = [gen.next_motion(gen.sample_start(rng), rng).kind for _ in range(120)]
    fraction = kinds.count("whole_arm") / len(kinds)
    assert 0.35 < fraction < 0.65
    config.motions.whole_arm_fraction = 0.0
    gen = _generator(config, plant, station)
    assert {gen.next_motion(gen.sample_start(rng), rng).kind for _ in range(20)} == {"babble"}
