"""The noisy-sensor model: its statistics match its parameters; ground truth stays exact."""

import copy

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from sepn_drake.config import DIAGRAMS_DIR, NoiseConfig, load_station_config
from sepn_drake.sim.noise import (
    NoisyCommandChannel,
    depth_edges,
    depth_sigma,
    jittered_camera_pose,
    noisy_depth,
)
from sepn_drake.sim.station import command_in_frame


def _config(**changes):
    return NoiseConfig(**{"enabled": True, **changes})


def test_axial_noise_follows_the_kinect_fit():
    config = _config(edge_dropout=0.0, random_dropout=0.0)
    assert depth_sigma(0.4, config) == pytest.approx(0.0012)
    assert depth_sigma(2.4, config) == pytest.approx(0.0012 + 0.0019 * 4)
    rng = np.random.default_rng(0)
    for z in (0.8, 1.5, 3.0):
        plane = np.full((200, 200), z, np.float32)
        error = noisy_depth(plane, config, rng).astype(np.float64) - z
        sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
        assert error.std() == pytest.approx(sigma, rel=0.03)
        assert abs(error.mean()) < 4 * sigma / 200
    # No depth stays no depth (0 too near, inf too far).
    holes = np.array([[0.0, np.inf]], np.float32)
    out = noisy_depth(holes, config, rng)
    assert out[0, 0] == 0 and np.isinf(out[0, 1])


def test_random_dropout_rate():
    config = _config(edge_dropout=0.0, random_dropout=0.05)
    out = noisy_depth(np.full((300, 300), 1.0, np.float32), config, np.random.default_rng(1))
    assert (out == 0).mean() == pytest.approx(0.05, abs=0.004)


def test_edge_dropout_only_at_depth_edges():
    config = _config(edge_dropout=0.6, random_dropout=0.0, edge_threshold=0.03)
    step = np.full((200, 40), 1.0, np.float32)
    step[:, 20:] = 2.0
    edges = depth_edges(step, config.edge_threshold)
    assert edges[:, 19:21].all() and not edges[:, :19].any() and not edges[:, 21:].any()
    out = noisy_depth(step, config, np.random.default_rng(2))
    assert (out[:, 19:21] == 0).mean() == pytest.approx(0.6, abs=0.06)
    assert not (out[:, :19] == 0).any() and not (out[:, 21:] == 0).any()


def test_camera_jitter_statistics():
    config = _config(camera_position_sigma=0.01, camera_rotation_sigma=0.02)
    rng = np.random.default_rng(3)
    X = np.eye(4)
    X[:3, 3] = [0.5, -1.0, 0.2]
    samples = np.stack([jittered_camera_pose(X, config, rng) for _ in range(2000)])
    assert samples[:, :3, 3].std(axis=0) == pytest.approx([0.01] * 3, rel=0.08)
    np.testing.assert_allclose(samples[:, :3, 3].mean(axis=0), X[:3, 3], atol=0.001)
    angles = np.arccos(np.clip((np.trace(samples[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1))
    # The angle of a 3D Gaussian rotation vector has rms sigma * sqrt(3).
    assert np.sqrt((angles**2).mean()) == pytest.approx(0.02 * np.sqrt(3), rel=0.08)
    R = samples[0, :3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_command_latency_and_velocity_noise(station):
    """A command reaches the arm a frame late (what the recorder logs as applied is what
    the channel outputs during that frame), with noise of the configured size; a clean
    station passes the command through."""
    channel = NoisyCommandChannel(_config(command_latency_frames=1), 30.0, seed=4, n=7)
    simulator = Simulator(channel)
    context = simulator.get_mutable_context()
    u = [np.full(7, k + 1.0) for k in range(3)]
    for k, expected in enumerate([np.zeros(7), u[0], u[1]]):
        if k:
            simulator.AdvanceTo(k / 30)
        channel.get_input_port().FixValue(context, u[k])
        np.testing.assert_array_equal(channel.command_in_frame(context, k), expected)
    simulator.AdvanceTo(2.5 / 30)
    np.testing.assert_array_equal(channel.get_output_port().Eval(context), u[1])

    noisy = NoisyCommandChannel(_config(command_latency_frames=0, velocity_noise_sigma=0.05),
                                30.0, seed=5, n=7)
    context = noisy.CreateDefaultContext()
    noisy.get_input_port().FixValue(context, np.ones(7))
    errors = np.stack([noisy.command_in_frame(context, k) - 1.0 for k in range(2000)])
    assert errors.std() == pytest.approx(0.05, rel=0.05)
    noisy.set_seed(context, 6)  # another seed, other draws
    assert not np.array_equal(noisy.command_in_frame(context, 0) - 1.0, errors[0])

    station_context = station.CreateDefaultContext()
    station.GetInputPort("baxter.velocity_command").FixValue(station_context, np.ones(7))
    np.testing.assert_array_equal(command_in_frame(station, station_context, 3), np.ones(7))


def test_noisy_recording_keeps_ground_truth_exact(station):
    """A noisy trajectory: jittered camera, late noisy commands, noisy depth; the stored link
    poses are exactly the station's at the stored joint angles and camera pose."""
    from pydrake.math import RigidTransform

    from sepn_drake.data.recorder import Recorder
    from sepn_drake.sim.station import set_arm_positions

    config = load_station_config(DIAGRAMS_DIR / "noisy.yaml")
    assert config.noise.enabled and config.noise.command_latency_frames == 1
    recorder = Recorder(copy.deepcopy(config))
    seed = np.random.SeedSequence(7)
    traj = recorder.record_trajectory(seed, 12)
    data, attrs = traj["data"], traj["attrs"]
    offset = attrs["camera_pose"][:3, 3] - recorder.X_WC[:3, 3]
    assert 0 < np.linalg.norm(offset) < 5 * np.sqrt(3) * config.noise.camera_position_sigma
    # One frame late, plus noise of the configured size.
    residual = data["command_applied"][1:] - data["command"][:-1]
    assert residual.std() == pytest.approx(config.noise.velocity_noise_sigma, rel=0.35)
    np.testing.assert_array_equal(data["command_applied"][0] != 0, np.ones(7, bool))

    context = station.CreateDefaultContext()
    camera = station.GetSubsystemByName("camera")
    camera.SetX_PB(camera.GetMyMutableContextFromRoot(context),
                   RigidTransform(attrs["camera_pose"]))
    for k in (0, 11):
        set_arm_positions(station, context, data["position"][k])
        poses = station.GetOutputPort("baxter.link_poses_in_camera").Eval(context)
        np.testing.assert_allclose(data["link_poses"][k], poses, atol=1e-9)
        # Labels are exact; only where dropped sensor pixels tip a mixed block's majority
        # does the model's part image differ.
        parts = station.GetOutputPort("camera.part_image").Eval(context)
        assert (data["parts"][k] == parts).mean() > 0.97
        clean = station.GetOutputPort("camera.depth_image").Eval(context).data[:, :, 0]
        stored = data["points"][k][2]
        both = (stored > 0) & (clean > 0)
        error = np.abs(stored[both] - clean[both])
        # Noise drawn per sensor pixel and averaged over 4x4: sub-millimetre in the median.
        assert 0.0001 < np.median(error) < 0.005
