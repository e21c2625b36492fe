"""Sampling right-arm configurations from the data distribution of the config."""

from __future__ import annotations

import numpy as np


def sample_configurations(sampling_config, lower, upper, n: int,
                          rng: np.random.Generator) -> np.ndarray:
    """(n, 7) joint positions uniform in center +- half_range, clipped to the limits."""
    center = np.asarray(sampling_config.center, float)
    half = np.asarray(sampling_config.half_range, float)
    lo = np.maximum(center - half, lower)
    hi = np.minimum(center + half, upper)
    return lo + (hi - lo) * rng.random((n, len(center)))
