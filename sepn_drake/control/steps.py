"""Algorithm 1's step maths on a residual function r(U), no state and no Drake: the error,
the finite-difference Jacobian from one batched call, and the Gauss-Newton and backprop
steps (eps 1e-3 and damping 1e-4 by default, ``ServoConfig``)."""

import numpy as np


def error_of(residual: np.ndarray, scale: float) -> float:
    return float(scale * 0.5 * np.mean(np.square(residual)))


def finite_difference_jacobian(residuals, n: int, eps: float):
    """r(0) (m,) and J (n, m) with J[i] = (r(eps e_i) - r(0)) / eps, from ONE batched call
    of ``residuals`` on the (n + 1, n) controls [0; eps I]."""
    controls = np.vstack([np.zeros((1, n)), eps * np.eye(n)])
    r = np.asarray(residuals(controls), dtype=np.float64).reshape(n + 1, -1)
    return r[0], (r[1:] - r[0]) / eps


def gauss_newton_step(r0: np.ndarray, J: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares: the u minimising ||r0 + J^T u||^2 + damping ||u||^2."""
    n = J.shape[0]
    return -np.linalg.solve(J @ J.T + damping * np.eye(n), J @ r0)


def backprop_step(r0: np.ndarray, J: np.ndarray, scale: float) -> np.ndarray:
    """Minus the gradient, at u = 0, of scale * 0.5 * mean(r(u)^2)."""
    return -scale * (J @ r0) / r0.size
