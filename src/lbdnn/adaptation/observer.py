"""State-derivative observer (paper eq. (observer_2), SPEC §3), in integral form.

    d/dt r̂ = g u − ẍ_d + α1 (r − α1 e) + f̂ + α2 r̃
    f̂(t)   = f̂(t0) + k_f (r̃(t) − r̃(t0)) + ∫_{t0}^{t} (k_f α2 + 1) r̃ dτ,   r̃ = r − r̂

with ``r̂(t0) = r(t0)`` and ``f̂(t0) = 0``.  ``ṙ̃`` is never needed.  States step
once per control period by forward Euler (stable at the paper's gains:
the error dynamics ``ṙ̃ = f̃ − α2 r̃`` have ``Δt·α2 = 0.1``).
"""
from __future__ import annotations

import numpy as np


class StateDerivativeObserver:
    """Estimates ``f(x, ẋ)`` from ``r`` and the applied input."""

    def __init__(self, n: int, alpha1: float, alpha2: float, k_f: float):
        self.n = n
        self.alpha1, self.alpha2, self.k_f = float(alpha1), float(alpha2), float(k_f)
        self.reset()

    def reset(self) -> None:
        self.r_hat = np.zeros(self.n)
        self.integral = np.zeros(self.n)   # ∫ (k_f α2 + 1) r̃ dτ
        self.r_tilde0 = np.zeros(self.n)
        self.f_hat = np.zeros(self.n)
        self.started = False

    def estimate(self, r: np.ndarray) -> np.ndarray:
        """``f̂`` at the current sample, given the current ``r`` (sets ``r̂(t0) = r(t0)`` on the first call)."""
        if not self.started:
            self.r_hat[:] = r
            self.started = True
        r_tilde = r - self.r_hat
        self.f_hat = self.k_f * (r_tilde - self.r_tilde0) + self.integral
        self._r_tilde = r_tilde
        return self.f_hat

    def advance(self, dt: float, e: np.ndarray, r: np.ndarray, gu: np.ndarray, xdd_ref: np.ndarray) -> None:
        """One Euler step of ``r̂`` and the integral with the sample's ``e, r, g u, ẍ_d``."""
        rt = self._r_tilde
        a1 = self.alpha1
        self.r_hat += dt * (gu - xdd_ref + a1 * (r - a1 * e) + self.f_hat + self.alpha2 * rt)
        self.integral += dt * (self.k_f * self.alpha2 + 1.0) * rt

    def state(self) -> dict:
        return {"r_hat": self.r_hat.copy(), "integral": self.integral.copy(), "f_hat": self.f_hat.copy()}
