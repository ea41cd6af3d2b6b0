"""The composite adaptation law — paper eq. (12) (``eq:adapt law``), with eq. (13) for Γ.

    dθ̂/dt = proj( −k_θ Γ(t) θ̂ + Γ(t) Φ'ᵀ(X, θ̂) (r + α3 E) ),      E = f̂ − Φ(X, θ̂)  (eq. (11))

Discrete form, once per control period Δt, with ``H = Φ'(X_k, θ̂_k)``:

    1. Γ_{k+1} = LS-update(Γ_k, H, Δt)                      (eq. (13), exact rank-n step)
    2. θ̂_{k+1} = θ̂_k + Δt · proj(Γ̃ (Hᵀ(r_k + α3 E_k) − k_θ θ̂_k)),
       Γ̃ = (Γ_{k+1}⁻¹ + Δt α3 HᵀH)⁻¹                         (semi-implicit in E, see below)
    3. θ̂_{k+1} ← radial clip onto ‖θ̂‖ ≤ θ̄ + ε          (discrete-time safeguard)

Why semi-implicit.  Near θ*, the prediction-error term is a gradient step on
½‖f̂ − Φ(X, θ̂)‖² with gain ``Δt α3 Γ``: the explicit step is stable only while
``Δt α3 λ_max(Γ HᵀH) < 2``.  Updating Γ first (SPEC §3) bounds ``Δt λ(Γ⁺HᵀH)``
by 1, not by 2/α3, so with α3 = 20 the explicit step still oscillates whenever a
new direction of Φ' is excited with ``‖Φ'‖² ≳ 5`` (seen on the two-link: bursts
of 8° error recurring through the run).  Treating ``E ≈ E_k − H δθ`` implicitly
gives ``(I + Δt α3 Γ⁺HᵀH) δθ = Δt Γ⁺ y``, i.e. the gain Γ̃ above, whose
contraction factor ``Δt α3 μ / (1 + Δt α3 μ) < 1`` is stable for every step size;
it is the same continuous-time law (it differs from the explicit step by O(Δt²)).
By Woodbury, ``Γ̃ v = Γ⁺v − K (I/(Δt α3) + H K)⁻¹ H Γ⁺ v`` with ``K = Γ⁺Hᵀ``: an
n×n solve on top of the O(n p²) work already done.

Fast path (``fast=True``, default).  ``K = Γ⁺Hᵀ`` comes from the gain update
(``LeastSquaresGain.last_gain_Ht``, O(n²p) from the update's own ``K`` and
``W``) instead of a second O(n p²) product, so the θ̂ step costs one product
``Γ⁺y`` (a symmetric ``dsymv``) and an n×n Cholesky solve.  ``fast=False`` is
the reference transcription; both agree to rounding (tests/test_bench.py).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from .least_squares import LeastSquaresGain
from .projection import BallProjection


class CompositeAdaptation:
    """θ̂ and Γ of the composite Lb-DNN."""

    uses_prediction_error = True

    def __init__(self, theta0: np.ndarray, gain: LeastSquaresGain, alpha3: float, k_theta: float,
                 projection: BallProjection, fast: bool = True):
        self.fast = bool(fast)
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
        if not self.fast:
            return self._update_reference(dt, H, r, E)
        gain = self.gain
        gain.update(H, dt)                                          # 1. Γ first
        y = H.T @ (r + self.alpha3 * E)                             # Φ'ᵀ(r + α3 E)
        y -= self.k_theta * self.theta                              #   − k_θ θ̂
        K = getattr(gain, "last_gain_Ht", None)                     # Γ⁺Hᵀ from the update (O(n²p))
        if K is None:                                               # Γ frozen (or a gain without it)
            K = gain.matvec(H.T)
        S = H @ K
        for i in range(S.shape[0]):                                 # S = I/(Δt α3) + HK
            S[i, i] += 1.0 / (dt * self.alpha3)
        L, info = lapack.dpotrf(S, lower=1)                         # S ≻ 0: Cholesky, n×n
        if info != 0:
            raise np.linalg.LinAlgError("θ̂ step: I/(Δt α3) + HΓ⁺Hᵀ is not positive definite")

        def gamma_tilde(v):                                         # Γ̃ v (Woodbury)
            Gv = gain.matvec(v)
            z, _ = lapack.dpotrs(L, H @ Gv, lower=1)
            Gv -= K @ z
            return Gv

        direction = gamma_tilde(y)
        self.projection.apply(self.theta, direction, gamma_tilde)
        self.theta += dt * direction                                # 2. Euler step
        self.projection.clip_to_ball(self.theta)                    # 3.

    def _update_reference(self, dt: float, H: np.ndarray, r: np.ndarray, E: np.ndarray) -> None:
        """The reference transcription of steps 1–3 (recomputes Γ⁺Hᵀ, explicit n×n inverse)."""
        self.gain.update(H, dt)                                     # 1. Γ first
        y = H.T @ (r + self.alpha3 * E)                             # Φ'ᵀ(r + α3 E)
        y -= self.k_theta * self.theta                              #   − k_θ θ̂
        K = self.gain.matvec(H.T)                                   # Γ⁺Hᵀ, p×n
        S = H @ K
        S.flat[:: S.shape[0] + 1] += 1.0 / (dt * self.alpha3)
        S_inv = np.linalg.inv(S)                                    # n×n

        def gamma_tilde(v):                                         # Γ̃ v (Woodbury)
            Gv = self.gain.matvec(v)
            return Gv - K @ (S_inv @ (H @ Gv))

        direction = gamma_tilde(y)
        self.projection.apply(self.theta, direction, gamma_tilde)
        self.theta += dt * direction                                # 2. Euler step
        self.projection.clip_to_ball(self.theta)                    # 3.

    def diagnostics(self) -> dict:
        return {"theta_norm": float(np.sqrt(self.theta @ self.theta)), **self.gain.diagnostics()}
