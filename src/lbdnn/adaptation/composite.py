"""The composite adaptation law — paper eq. (12) (``eq:adapt law``), with eq. (13) for Γ.

    dθ̂/dt = proj( −k_θ Γ(t) θ̂ + Γ(t) Φ'ᵀ(X, θ̂) (r + α3 E) ),      E = f̂ − Φ(X, θ̂)  (eq. (11))

Discrete form, once per control period Δt, with ``H = Φ'(X_k, θ̂_k)``:

    1. Γ_{k+1} = LS-update(Γ_k, H, Δt)                      (eq. (13), exact rank-n step)
    2. θ̂_{k+1} = θ̂_k + Δt · proj(Γ_{k+1} (Hᵀ(r_k + α3 E_k) − k_θ θ̂_k))
    3. θ̂_{k+1} ← radial clip onto ‖θ̂‖ ≤ θ̄ + ε          (discrete-time safeguard)

Γ is updated *first* and the new Γ used in the same step: the exact update
already contracts Γ in the excited directions, which keeps the explicit θ̂ step
inside its stability limit (SPEC §3: with Γ from before its update the 10×10
network violates ``Δt α3 λ_max(ΓΦ'ᵀΦ') < 2`` at t = 0 and θ̂ diverges).
"""
from __future__ import annotations

import numpy as np

from .least_squares import LeastSquaresGain
from .projection import BallProjection


class CompositeAdaptation:
    """θ̂ and Γ of the composite Lb-DNN."""

    uses_prediction_error = True

    def __init__(self, theta0: np.ndarray, gain: LeastSquaresGain, alpha3: float, k_theta: float,
                 projection: BallProjection):
        self.theta0 = np.array(theta0, dtype=float)
        self.gain = gain
        self.alpha3 = float(alpha3)
        self.k_theta = float(k_theta)
        self.projection = projection
        self.reset()

    def reset(self) -> None:
        self.theta = self.theta0.copy()
        self.gain.reset()

    def update(self, dt: float, H: np.ndarray, r: np.ndarray, E: np.ndarray) -> None:
        self.gain.update(H, dt)                                     # 1. Γ first
        y = H.T @ (r + self.alpha3 * E)                             # Φ'ᵀ(r + α3 E)
        y -= self.k_theta * self.theta                              #   − k_θ θ̂
        direction = self.gain.matvec(y)                             # Γ(…)
        self.projection.apply(self.theta, direction, self.gain.matvec)
        self.theta += dt * direction                                # 2. Euler step
        self.projection.clip_to_ball(self.theta)                    # 3.

    def diagnostics(self) -> dict:
        return {"theta_norm": float(np.sqrt(self.theta @ self.theta)), **self.gain.diagnostics()}
