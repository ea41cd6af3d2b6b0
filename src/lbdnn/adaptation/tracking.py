"""Tracking-error-based Lb-DNN adaptation (Patil et al. 2022), the baseline:

    dθ̂/dt = proj(−k_θ Γ0 θ̂ + Γ0 Φ'ᵀ r),   Γ0 = γ0 I constant.

One implementation, :func:`tracking_step` (a numba kernel; ``.py_func`` runs it eagerly).
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import number_rule
from ..jit import kernel
from ..watch import store, watched
from .inputs import law_inputs, theta_rule
from .projection import BallProjection, euler_step_clipped, project_out, projection_weight


@kernel
def tracking_step(theta, H, r, dt, gamma0, k_theta, theta_bar, proj_den, radius, direction, Gg):
    """One Euler step of the law above with projection and the radial clip; True when projection was active."""
    n, p = H.shape
    for q in range(p):                  # the sweeps run along p (vectorized), the terms in the same order
        direction[q] = 0.0
    for i in range(n):
        ri, hi = r[i], H[i]
        for q in range(p):
            direction[q] += hi[q] * ri
    for q in range(p):
        direction[q] = (direction[q] - k_theta * theta[q]) * gamma0
    weight = projection_weight(theta, direction, theta_bar, proj_den)
    if weight > 0.0:
        for q in range(p):
            Gg[q] = gamma0 * theta[q]
        project_out(theta, direction, weight, Gg)
    euler_step_clipped(theta, direction, dt, radius)
    return weight > 0.0


class TrackingAdaptation:
    """θ̂ adapted from the tracking error only, constant scalar gain."""

    uses_prediction_error = False
    # what the compiled step caches or reads at every sample (lbdnn.watch)
    # (the gains and θ̂ meet their rules when written: the compiled step reads them unchecked)
    gamma0 = watched("gamma0", rule=number_rule("adaptation.gamma0"))
    k_theta = watched("k_theta", rule=number_rule("adaptation.k_theta", allow_zero=True))
    projection = watched("projection")
    theta = watched("theta", rule=theta_rule)

    def __init__(self, theta0: np.ndarray, gamma0: float, k_theta: float, projection: BallProjection):
        self.theta0 = np.array(theta0, dtype=float)
        self.gamma0 = float(gamma0)
        self.k_theta = float(k_theta)
        self.projection = projection
        self._work = (np.empty(self.theta0.size), np.empty(self.theta0.size))
        self.reset()

    def reset(self) -> None:
        store(self, theta=self.theta0.copy())     # θ̂(0) as built, past the rule for writes from outside

    def kernel_args(self) -> tuple:
        """What follows ``(θ, H, r, Δt)`` in :func:`tracking_step`."""
        pr = self.projection
        return (self.gamma0, self.k_theta, pr.theta_bar, pr._den, pr.radius, *self._work)

    def update(self, dt: float, H: np.ndarray, r: np.ndarray, E=None) -> None:
        dt, H, r, _ = law_inputs(self.theta.size, dt, H, r)
        if tracking_step(self.theta, H, r, dt, *self.kernel_args()):
            self.projection.active_steps += 1

    def diagnostics(self) -> dict:
        return {"theta_norm": math.sqrt(self.theta.dot(self.theta))}
