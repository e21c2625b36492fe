"""The model monitor: whether the transition still predicts what the servo observes.

Every step the servo records the residual it observed and the one the transition predicted
for the next step under the command it chose (``predict``); at the next step the two are
compared with what was then observed (``check``). Over the last ``window`` steps, when the
model predicted no better than "no motion" would have (skill below ``min_skill``) while the
servo commanded real motion (mean predicted step at least ``min_motion`` x the first
step's), the model is wrong about what it sees: the servo stops, failed. It watches while
the error is above ``above`` x the initial error: near the goal the sensor's noise, not the
model, dominates the one-step change. The records live in the ``ServoState``
(``servo_logic``): ``surprise``, ``surprise_count``, ``recent_surprise``, ``first_motion``.
"""

import dataclasses

import numpy as np


@dataclasses.dataclass
class MonitorConfig:
    """The model monitor's settings (``ServoConfig.monitor``); window 0 disables it."""

    window: int = 10
    min_skill: float = 0.0
    min_motion: float = 0.1
    above: float = 0.05

    def validate(self) -> None:
        if self.window < 0:
            raise ValueError(f"servo monitor.window ({self.window}) must be >= 0.")


def predict(config: MonitorConfig, s, r0: np.ndarray, residuals, u: np.ndarray) -> None:
    """Stores in the state ``s`` the observed ``r0`` and the residual the model predicts
    one period after the command ``u`` (the controlled joints'). A model trained on frame
    pairs h periods apart predicts h periods ahead (``residuals.horizon``; None: residuals
    not comparable step to step, and nothing is stored)."""
    horizon = getattr(residuals, "horizon", 1.0)
    if config.window and horizon:
        predicted = np.asarray(residuals(u[None]), np.float64).reshape(-1)
        s.last_residual = r0
        s.predicted_residual = r0 + (predicted - r0) / horizon


def check(config: MonitorConfig, s, r0: np.ndarray) -> str:
    """Records in ``s`` how well last step's prediction matched ``r0``; returns why the
    model is wrong, or ''."""
    if not config.window or s.predicted_residual is None \
            or s.predicted_residual.shape != r0.shape:  # point space: pixels change
        return ""
    s.surprise = (float(np.linalg.norm(r0 - s.predicted_residual)),
                  float(np.linalg.norm(r0 - s.last_residual)),
                  float(np.linalg.norm(s.predicted_residual - s.last_residual)))
    s.surprise_count += 1
    if s.surprise_count == 1:
        s.first_motion = s.surprise[2]
    s.recent_surprise = (s.recent_surprise + (s.surprise,))[-config.window:]
    if len(s.recent_surprise) < config.window or s.error < config.above * s.first_error:
        return ""
    missed, still, moved = np.array(s.recent_surprise).sum(0)
    skill = 1.0 - missed / max(still, 1e-12)
    if moved >= config.min_motion * s.first_motion * config.window \
            and skill < config.min_skill:
        return (f"model monitor: over the last {config.window} steps the model predicted "
                f"the next observation no better than no motion (skill {skill:.2f} < "
                f"{config.min_skill}): what it sees is not what it predicts")
    return ""
