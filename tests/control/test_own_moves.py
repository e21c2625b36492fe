"""The finisher (control/own_moves.py): its read-out, its far-stall test and its moves, on
synthetic images whose map from the joints is known, so that what it reads can be checked."""

import dataclasses

import numpy as np
import pytest

from sepn_drake.control.own_moves import (
    OwnMovesConfig,
    OwnMovesLogic,
    forward_residuals,
    ridge_readout,
)
from sepn_drake.control.servo_config import ServoConfig, apply_overrides

RATE = 30.0


def test_the_ridge_readout_reads_a_linear_map_from_few_noisy_samples():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 500))
    Y = rng.uniform(-0.02, 0.02, (40, 6))
    X = Y @ A + rng.normal(0, 1e-4, (40, 500)) + 1.0
    y_goal = rng.uniform(-0.01, 0.01, 6)
    estimate = ridge_readout(X, Y, y_goal @ A + 1.0, [1e-6, 1e-4, 1e-2, 1.0])
    assert np.max(np.abs(estimate - y_goal)) < 1e-3  # rad: far inside the moves' spread
    # A weight far too large shrinks the read-out towards the samples' mean.
    shrunk = ridge_readout(X, Y, y_goal @ A + 1.0, [1e3])
    assert np.max(np.abs(shrunk - Y.mean(0))) < np.max(np.abs(estimate - Y.mean(0)))


def test_the_forward_model_explains_a_goal_it_spans_and_not_one_it_does_not():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 300))
    D = rng.uniform(-0.03, 0.03, (20, 6))
    X = D @ A + rng.normal(0, 1e-3, (20, 300))
    near, own = forward_residuals(X, D, rng.uniform(-0.02, 0.02, 6) @ A)
    far, _ = forward_residuals(X, D, rng.normal(0, 0.1, 300))  # no move of these joints
    assert near < 3 * own < far


class Camera:
    """Images as a function of the six joints: linear in five, and in w0 bumps of 17
    degrees' width spread over +-90 (each pixel its own), so that w0 reads linearly only
    near where the arm is and the image tells every w0 apart."""

    def __init__(self, goal, seed=0, noise=0.0):
        rng = np.random.default_rng(seed)
        self.goal, self.noise, self.rng = np.asarray(goal), noise, rng
        self.A = rng.normal(size=(6, 400))
        self.centres = rng.uniform(-1.6, 1.6, 400)

    def __call__(self, q):
        d = np.asarray(q) - self.goal
        x = d[[0, 1, 2, 3, 5]] @ self.A[[0, 1, 2, 3, 5]] + 0.05 * np.exp(
            -(((d[4] - self.centres) / 0.3) ** 2))
        return x + self.rng.normal(0, self.noise, x.shape) if self.noise else x


def run(logic: OwnMovesLogic, camera, q0, steps=4000):
    """The finisher in a kinematic loop (the arm is where it is commanded): returns the
    final joints, the reason and every command it sent."""
    state = logic.start(400)
    q, commands = np.asarray(q0, float).copy(), []
    goal_image = camera(camera.goal)
    for _ in range(steps):
        state, u, done, reason = logic.step(state, lambda q=q: (camera(q), goal_image))
        commands.append(u)
        q = q + u / RATE
        if done:
            return q, reason, np.asarray(commands), state
    raise AssertionError("the finisher did not stop")


def test_the_finisher_homes_from_a_few_degrees_and_stops_on_its_own_estimate():
    goal = np.zeros(6)
    camera = Camera(goal)
    config = OwnMovesConfig(enabled=True, recover=False)
    logic = OwnMovesLogic(config, list(range(6)), u_max=1.0, rate_hz=RATE)
    q, reason, commands, state = run(logic, camera, np.radians([3, -2, 4, -3, 4, 2]))
    assert np.degrees(np.abs(q - goal)).max() < 0.3, np.degrees(q - goal)
    assert reason.startswith("own moves: finished")
    assert state.estimate_deg < config.stop_deg
    assert np.abs(commands).max() <= 1.0 + 1e-12  # the velocity limit, every joint


def test_its_labels_are_its_own_commands_so_an_offset_start_changes_nothing():
    """The finisher never reads the joints: from the same offset to the goal, two arms at
    different absolute positions send the same commands."""
    config = OwnMovesConfig(enabled=True, recover=False)
    logic = OwnMovesLogic(config, list(range(6)), u_max=1.0, rate_hz=RATE)
    offset = np.radians([2, 1, -2, 1, 3, -1])
    runs = []
    for base in (np.zeros(6), np.full(6, 0.7)):
        camera = Camera(base)
        runs.append(run(logic, camera, base + offset)[2])
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-9)


def test_a_far_stall_fires_the_recovery_and_the_anchors_bring_w0_home():
    goal = np.zeros(6)
    camera = Camera(goal)
    config = OwnMovesConfig(enabled=True, anchor_spacing_deg=[10.0], anchor_span_deg=[60.0])
    logic = OwnMovesLogic(config, list(range(6)), u_max=1.0, rate_hz=RATE)
    start = np.radians([1, -1, 1, 1, 40, -1])
    q, _, _, state = run(logic, camera, start)
    assert state.recovered
    assert np.degrees(np.abs(q - goal)).max() < 1.5, np.degrees(q - goal)
    # Near a goal the same test stays quiet.
    q, _, _, state = run(logic, camera, np.radians([1, -1, 1, 1, 1, -1]))
    assert not state.recovered and state.end_ratio < config.end_ratio


def test_settings_are_checked_by_name():
    with pytest.raises(ValueError, match="own_moves.moves"):
        OwnMovesConfig(moves=0).validate()
    with pytest.raises(ValueError, match="anchor_joints"):
        OwnMovesConfig(anchor_joints=[4, 5]).validate()
    with pytest.raises(ValueError, match="not controlled"):
        OwnMovesLogic(OwnMovesConfig(anchor_joints=[6]), list(range(6)), 1.0, RATE)
    config = apply_overrides(ServoConfig(), {"own_moves.enabled": True, "own_moves.rounds": 4})
    assert config.own_moves.enabled and config.own_moves.rounds == 4
    assert dataclasses.replace(config.own_moves).validate() is None


def test_keep_out_holds_during_its_moves_and_blocks_anchors_beyond_a_box():
    """A box at w0 > 0.5 degrees (in the offsets' own terms): no move, no centre and no
    anchor the finisher goes to lies in it, and anchors past it are not visited."""
    goal = np.zeros(6)
    camera = Camera(goal)
    blocked = np.radians(0.5)
    visited = []

    def allowed(offsets):
        offsets = np.atleast_2d(offsets)
        visited.append(offsets[:, 4].max())
        return offsets[:, 4] < blocked

    config = OwnMovesConfig(enabled=True, recover=False, rounds=3)
    logic = OwnMovesLogic(config, list(range(6)), u_max=1.0, rate_hz=RATE)
    state = logic.start(400)
    q, goal_image = np.radians([1, -1, 1, 1, -1, 1]), camera(goal)
    start = q.copy()
    for _ in range(3000):
        state, u, done, _ = logic.step(state, lambda q=q: (camera(q), goal_image), allowed)
        q = q + u / RATE
        assert q[4] - start[4] < blocked + 1e-9  # every move, and the path to it
        if done:
            break
    assert done and visited
    # The anchors: none past the box (+w0) is kept, every one on the free side is.
    s = dataclasses.replace(state, recovered=False, centre=np.zeros(6))
    anchors = logic._start_anchors(s, 0).anchors
    assert anchors[:, 4].max() < blocked and len(anchors) == 7  # 0, -15, ..., -90
