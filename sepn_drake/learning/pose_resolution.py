"""Pose resolution near goals: how precisely a pose space pins the joints where the servo
stops.

The measure the servo needs, which flow error does not see. At each goal of a development
task set (never the 11 tasks of ``diagrams/tasks.yaml``), the six controlled joints are
moved at random by up to ``max_deg`` degrees and the station renders each configuration.
The pose change is fit linearly in the joint change, dP ~ dq J + b:

- ``linear_share``: the share of the pose change's variance the fit explains (1 for the
  true link poses at this scale);
- ``rms_deg``: each joint recovered from the poses through the fit, dq = argmin
  ||dq J + b - dP||, cross-fitted (fit on one half of the moves, recover the other);
  the RMS error per joint in degrees.

Both are medians over the goals. A pose space that cannot resolve a joint to a fraction
of a degree cannot servo it there.
"""

from __future__ import annotations

import numpy as np

from ..sim.station import joint_limits, make_station, set_arm_positions

CONTROLLED_JOINTS = 6  # w2 is practically invisible in depth (studies/sensor_levers)


def render_near_goals(station_config, goals, samples: int = 32, max_deg: float = 1.0,
                      seed: int = 0, joints: int = CONTROLLED_JOINTS) -> dict:
    """The station's point clouds at each goal and at ``samples`` random moves of up to
    ``max_deg`` on the first ``joints`` joints: ``dq`` (G, N, joints) rad, ``points``
    (G, N + 1, 3, H, W) (index 0 the goal itself), ``joint_angles`` (G, N + 1, 7) and the
    true link poses ``true_poses`` (G, N + 1, 7, 3, 4)."""
    if samples < 2 * (joints + 2):
        raise ValueError(f"samples must be at least {2 * (joints + 2)} (two halves that each "
                         f"fit {joints + 1} parameters), got {samples}.")
    station = make_station(station_config)
    context = station.CreateDefaultContext()
    lower, upper = joint_limits(station)
    rng = np.random.default_rng(seed)
    cloud = station.GetOutputPort("camera.point_cloud_image")
    links = station.GetOutputPort("baxter.link_poses_in_camera")
    out = {"dq": [], "points": [], "joint_angles": [], "true_poses": []}
    for goal in goals:
        goal = np.asarray(goal, float)
        dq = np.radians(rng.uniform(-max_deg, max_deg, (samples, joints)))
        qs = np.tile(goal, (samples + 1, 1))
        qs[1:, :joints] += dq
        qs = np.clip(qs, lower, upper)
        dq = (qs[1:] - qs[0])[:, :joints]  # what the clip left
        points, poses = [], []
        for q in qs:
            set_arm_positions(station, context, q)
            points.append(cloud.Eval(context).copy())
            poses.append(links.Eval(context)[:, :3, :].copy())
        out["dq"].append(dq)
        out["points"].append(np.stack(points))
        out["joint_angles"].append(qs.astype(np.float32))
        out["true_poses"].append(np.stack(poses))
    return {k: np.stack(v) for k, v in out.items()}


def encode_renders(encoder, renders: dict) -> np.ndarray:
    """(G, N + 1, m): ``encoder(points, joint_angles)``'s output, flattened, for each of
    ``render_near_goals``' renders (one call a render, as a servo encodes)."""
    return np.array([np.stack([np.asarray(encoder(p, q), np.float64).reshape(-1)
                               for p, q in zip(P, Q)])
                     for P, Q in zip(renders["points"], renders["joint_angles"])])


def local_fit(dq: np.ndarray, dp: np.ndarray) -> tuple:
    """dP ~ dq J + b by least squares: J (j, m), b (m,) and the residual covariance (m, m)
    (divided by N - j - 1)."""
    X = np.hstack([dq, np.ones((len(dq), 1))])
    coef, *_ = np.linalg.lstsq(X, dp, rcond=None)
    residual = dp - X @ coef
    cov = residual.T @ residual / max(len(dq) - X.shape[1], 1)
    return coef[:-1], coef[-1], cov


def recover(J: np.ndarray, b: np.ndarray, dp: np.ndarray, W=None) -> np.ndarray:
    """dq = argmin ||W (dq J + b - dP)|| for each row of dp (W symmetric; None: identity)."""
    A, y = J, dp - b
    if W is not None:
        A, y = J @ W, y @ W
    recovered, *_ = np.linalg.lstsq(A.T, y.T, rcond=None)
    return recovered.T


def cross_fitted_errors(dq: np.ndarray, dp: np.ndarray, W=None) -> np.ndarray:
    """The joints recovered through ``local_fit`` on one half of the moves and ``recover``
    (weighted by ``W``) on the other, each way round, minus the true moves: (N, j)."""
    half = len(dq) // 2
    folds = (np.arange(half), np.arange(half, len(dq)))
    errors = np.zeros_like(dq)
    for fit, test in (folds, folds[::-1]):
        J, b, _ = local_fit(dq[fit], dp[fit])
        errors[test] = recover(J, b, dp[test], W) - dq[test]
    return errors


def rms_deg(errors: np.ndarray) -> np.ndarray:
    """Per column, the RMS of errors in radians, in degrees."""
    return np.degrees(np.sqrt((errors ** 2).mean(axis=0)))


def resolution_of_poses(dq: np.ndarray, poses: np.ndarray) -> dict:
    """``linear_share`` and per-joint ``rms_deg`` (module docstring) of pose vectors
    ``poses`` (G, N + 1, m) (index 0 at the goal) under joint moves ``dq`` (G, N, j)."""
    shares, rms = [], []
    for d, p in zip(dq, poses):
        dp = (p[1:] - p[0]).astype(np.float64)
        X = np.hstack([d, np.ones((len(d), 1))])
        coef, *_ = np.linalg.lstsq(X, dp, rcond=None)
        total = ((dp - dp.mean(axis=0)) ** 2).sum()
        shares.append(1.0 - ((dp - X @ coef) ** 2).sum() / max(total, 1e-300))
        rms.append(rms_deg(cross_fitted_errors(d, dp)))
    rms = np.median(np.array(rms), axis=0)
    return {"linear_share": round(float(np.median(shares)), 3),
            "rms_deg": rms.round(3).tolist(),
            "worst_rms_deg": round(float(rms.max()), 3)}


def pose_resolution(pose_fn, renders: dict) -> dict:
    """The resolution of the poses ``pose_fn(points (N, 3, H, W), joint_angles (N, 7))`` ->
    (N, ...) array, one call per goal, on ``render_near_goals``' renders."""
    poses = np.array([np.asarray(pose_fn(points, qs)).reshape(len(points), -1)
                      for points, qs in zip(renders["points"], renders["joint_angles"])])
    return resolution_of_poses(renders["dq"], poses)


def true_pose_resolution(renders: dict) -> dict:
    """The same measure on the true link poses: the reference."""
    poses = renders["true_poses"].reshape(*renders["true_poses"].shape[:2], -1)
    return resolution_of_poses(renders["dq"], poses)


RIDGES = tuple(10.0 ** k for k in range(-3, 4))


def local_readout(dq: np.ndarray, features: np.ndarray, ridges=RIDGES) -> dict:
    """How precisely a per-goal linear read-out of ``features`` (G, N + 1, F) (index 0 at
    the goal; pixels or poses) gives the joints' moves ``dq`` (G, N, j): at each goal a
    ridge regression from the features' change (centred, one global scale) to dq, fit on
    one half of the moves and tested on the other, the best of ``ridges`` per joint (the
    method and its numbers: ``studies/goal_relative/README.md``, "The method behind it:
    the local read-out"). ``rms_deg`` and ``worst_rms_deg``: per joint, the median and
    the worst over the goals. As there, the ridge is the best of seven on the test half
    itself: a slightly optimistic bound, the same for every row it is compared with."""
    per_goal = []
    for d, f in zip(dq, features):
        x = (f[1:] - f[0]).astype(np.float64).reshape(len(d), -1)
        half = len(d) // 2
        fit, test = slice(0, half), slice(half, None)
        mean_x, mean_d = x[fit].mean(axis=0), d[fit].mean(axis=0)
        xf, xt = x[fit] - mean_x, x[test] - mean_x
        scale = np.sqrt((xf ** 2).mean()) or 1.0
        xf, xt = xf / scale, xt / scale
        # The dual form: the fit half has far fewer moves than pixels.
        gram = xf @ xf.T
        best = np.full(d.shape[1], np.inf)
        for ridge in ridges:
            alpha = np.linalg.solve(gram + ridge * np.eye(len(xf)), d[fit] - mean_d)
            error = xt @ (xf.T @ alpha) + mean_d - d[test]
            best = np.minimum(best, np.sqrt((error ** 2).mean(axis=0)))
        per_goal.append(np.degrees(best))
    per_goal = np.array(per_goal)
    return {"rms_deg": np.median(per_goal, axis=0).round(3).tolist(),
            "worst_rms_deg": per_goal.max(axis=0).round(3).tolist()}


def slope_over_residual(dq: np.ndarray, poses: np.ndarray) -> list[float]:
    """Each joint's slope over the local residual, the median over goals: fit dP ~ dq J + b
    at each goal (poses (G, N + 1, m), index 0 at the goal); the norm of joint j's row of J
    (the pose change a one-degree move of j makes) over the RMS norm of the fit's residual
    (what random moves of every joint leave unexplained). Below ~1 a joint's slope lies
    under the map's bumps and a Gauss-Newton step cannot follow it."""
    ratios = []
    for d, p in zip(dq, poses):
        dp = (p[1:] - p[0]).astype(np.float64).reshape(len(d), -1)
        J, _, cov = local_fit(np.degrees(d), dp)
        dof = max(len(d) - d.shape[1] - 1, 1)  # local_fit's divisor, undone: RMS over moves
        residual = np.sqrt(np.trace(cov) * dof / len(d))
        ratios.append(np.linalg.norm(J, axis=1) / max(residual, 1e-300))
    return np.median(np.array(ratios), axis=0).round(3).tolist()
