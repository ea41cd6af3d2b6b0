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

import math
import operator

import numpy as np

from ..errors import check_number
from ..jit import kernel
from ..watch import slot, store, watched


@kernel
def projection_weight(theta, direction, theta_bar, den):
    """``c(θ) ∇𝒫ᵀΓy`` with ``∇𝒫 ∝ θ`` — 0 when the projection is inactive (𝒫 < 0 or ∇𝒫ᵀΓy ≤ 0)."""
    sq = 0.0
    for q in range(theta.shape[0]):
        sq += theta[q] * theta[q]
    P = (sq - theta_bar * theta_bar) / den
    if P < 0.0:
        return 0.0
    gd = 0.0
    for q in range(theta.shape[0]):
        gd += theta[q] * direction[q]
    if gd <= 0.0:
        return 0.0
    return min(1.0, P) * gd


@kernel
def project_out(theta, direction, weight, Gg):
    """``direction −= weight Γ∇𝒫 / (∇𝒫ᵀΓ∇𝒫)`` with ``Gg = Γθ`` (the active branch of proj)."""
    tg = 0.0
    for q in range(theta.shape[0]):
        tg += theta[q] * Gg[q]
    coef = weight / tg
    for q in range(theta.shape[0]):
        direction[q] -= coef * Gg[q]


@kernel
def euler_step_clipped(theta, direction, dt, radius):
    """``θ ← θ + Δt·direction``, then rescaled radially onto ``‖θ‖ ≤ θ̄ + ε``."""
    sq = 0.0
    for q in range(theta.shape[0]):
        theta[q] += dt * direction[q]
        sq += theta[q] * theta[q]
    nrm = math.sqrt(sq)
    if nrm > radius:
        scale = radius / nrm
        for q in range(theta.shape[0]):
            theta[q] *= scale


class BallProjection:
    """Projection keeping ``‖θ̂‖ ≤ θ̄`` (with a boundary layer of width ``eps``)."""

    # what the compiled step reads at every sample (lbdnn.watch)
    radius, _den = watched("radius"), watched("_den")

    def __init__(self, theta_bar: float, eps: float):
        if not theta_bar > 0 or not eps > 0:
            raise ValueError(f"projection: theta_bar and eps must be > 0, got {theta_bar!r}, {eps!r}")
        self._theta_bar, self._eps = float(theta_bar), float(eps)
        self._derive()
        self._active = np.zeros(1, dtype=np.int64)
        self.active_steps = 0

    def _derive(self) -> None:
        """The ball's radius ``θ̄ + ε`` and the boundary layer's ``ε² + 2εθ̄``, which the laws read: one write."""
        store(self, radius=self._theta_bar + self._eps, _den=self._eps * self._eps + 2 * self._eps * self._theta_bar)

    def _size(name: str, doc: str) -> property:   # noqa: N805 — θ̄ or ε: checked, and the derived values follow
        field = "_" + name

        def set_(self, value):
            setattr(self, field, check_number(f"adaptation.projection.{name}", value))
            self._derive()
        return property(operator.attrgetter(field), set_, None, doc)

    theta_bar = _size("theta_bar", "θ̄, the ball's radius before its boundary layer (> 0, finite); writing it moves the "
                      "radius too.")
    eps = _size("eps", "ε, the width of the boundary layer (> 0, finite); writing it moves the radius too.")
    del _size

    # The count lives in a one-element array, which a controller's compiled step increments in place (bind).
    active_steps = slot("_active", 0, int, "Steps at which the projection was active.")

    def bind(self, active: np.ndarray) -> None:
        """Keep the count in ``active`` (one int64, e.g. a view of a controller's state array), from its value now."""
        active[0] = self._active[0]
        self._active = active

    def apply(self, theta: np.ndarray, direction: np.ndarray, gamma_times) -> np.ndarray:
        """Project ``direction = Γy`` at ``theta``; ``gamma_times(v)`` returns ``Γv``.

        Works in place on ``direction`` and returns it.  ``Γv`` is only
        computed when the projection is active (``O(p²)`` then, ``O(p)`` otherwise).
        """
        weight = projection_weight(theta, direction, self.theta_bar, self._den)
        if weight > 0.0:
            project_out(theta, direction, weight, np.ascontiguousarray(gamma_times(theta), dtype=float))
            self.active_steps += 1
        return direction

    def clip_to_ball(self, theta: np.ndarray) -> np.ndarray:
        """Radially rescale ``theta`` (in place) onto ``‖θ‖ ≤ θ̄ + ε`` after a discrete step."""
        euler_step_clipped(theta, np.zeros_like(theta), 0.0, self.radius)
        return theta
