"""Continuous projection onto a ball (Krstić, Kanellakopoulos & Kokotović 1995, App. E).

Convex function ``𝒫(θ) = (‖θ‖² − θ̄²) / (ε² + 2εθ̄)``: ``𝒫 ≤ 0`` on the ball
``‖θ‖ ≤ θ̄`` and ``𝒫 = 1`` on ``‖θ‖ = θ̄ + ε`` (the boundary layer).  For an update
direction ``Γy``:

    proj(Γy) = Γy                                   if 𝒫 < 0 or ∇𝒫ᵀΓy ≤ 0
             = Γy − c(θ) Γ∇𝒫 ∇𝒫ᵀΓy / (∇𝒫ᵀΓ∇𝒫)      otherwise,   c = min(1, 𝒫)

The Γ-weighted form keeps the Lyapunov analysis intact (θ̃ᵀΓ⁻¹ proj(·) ≤ θ̃ᵀy).
Continuous time keeps ‖θ‖ ≤ θ̄ + ε; a forward-Euler step can overshoot by O(Δt²),
so :func:`clip_to_ball` rescales radially onto ``θ̄ + ε`` after the step.
"""
from __future__ import annotations

import numpy as np


class BallProjection:
    """Projection keeping ``‖θ̂‖ ≤ θ̄`` (with a boundary layer of width ``eps``)."""

    def __init__(self, theta_bar: float, eps: float):
        if not theta_bar > 0 or not eps > 0:
            raise ValueError(f"projection: theta_bar and eps must be > 0, got {theta_bar!r}, {eps!r}")
        self.theta_bar = float(theta_bar)
        self.eps = float(eps)
        self.radius = self.theta_bar + self.eps
        self._den = eps * eps + 2 * eps * theta_bar
        self.active_steps = 0

    def apply(self, theta: np.ndarray, direction: np.ndarray, gamma_times) -> np.ndarray:
        """Project ``direction = Γy`` at ``theta``; ``gamma_times(v)`` returns ``Γv``.

        Works in place on ``direction`` and returns it.  ``Γv`` is only
        computed when the projection is active (``O(p²)`` then, ``O(p)`` otherwise).
        """
        sq = float(theta @ theta)
        P = (sq - self.theta_bar ** 2) / self._den
        if P < 0.0:
            return direction
        grad = theta  # ∇𝒫 ∝ θ; the scale cancels in the formula
        gd = float(grad @ direction)
        if gd <= 0.0:
            return direction
        Gg = gamma_times(grad)
        direction -= (min(1.0, P) * gd / float(grad @ Gg)) * Gg
        self.active_steps += 1
        return direction

    def clip_to_ball(self, theta: np.ndarray) -> np.ndarray:
        """Radially rescale ``theta`` (in place) onto ``‖θ‖ ≤ θ̄ + ε`` after a discrete step."""
        nrm = float(np.sqrt(theta @ theta))
        if nrm > self.radius:
            theta *= self.radius / nrm
        return theta
