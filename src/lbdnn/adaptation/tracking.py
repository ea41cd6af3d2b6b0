"""Tracking-error-based Lb-DNN adaptation (Patil et al. 2022), the baseline:

    dθ̂/dt = proj(−k_θ Γ0 θ̂ + Γ0 Φ'ᵀ r),   Γ0 = γ0 I constant.
"""
from __future__ import annotations

import numpy as np

from .projection import BallProjection


class TrackingAdaptation:
    """θ̂ adapted from the tracking error only, constant scalar gain."""

    uses_prediction_error = False

    def __init__(self, theta0: np.ndarray, gamma0: float, k_theta: float, projection: BallProjection):
        self.theta0 = np.array(theta0, dtype=float)
        self.gamma0 = float(gamma0)
        self.k_theta = float(k_theta)
        self.projection = projection
        self.reset()

    def reset(self) -> None:
        self.theta = self.theta0.copy()

    def _gamma_times(self, v):
        return self.gamma0 * v

    def update(self, dt: float, H: np.ndarray, r: np.ndarray, E=None) -> None:
        direction = H.T @ r
        direction -= self.k_theta * self.theta
        direction *= self.gamma0
        self.projection.apply(self.theta, direction, self._gamma_times)
        self.theta += dt * direction
        self.projection.clip_to_ball(self.theta)

    def diagnostics(self) -> dict:
        return {"theta_norm": float(np.sqrt(self.theta @ self.theta))}
