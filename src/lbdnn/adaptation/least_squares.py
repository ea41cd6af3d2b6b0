"""Least-squares adaptation gain Γ with a bounded-gain forgetting factor (eqs. (13)–(14)).

Continuous law (paper eq. (Gamma update), eq. (beta)):

    d/dt Γ⁻¹ = −β(t) Γ⁻¹ + Φ'ᵀΦ'    while λ_Γ,min < λ_min(Γ) and λ_max(Γ) < λ_Γ,max, else 0
    β(t)     = β0 (1 − ‖Γ(t)‖ / κ0)

Discrete step (control period Δt, ``H = Φ'`` and β held over the period) — the
*exact* solution of the linear ODE for ``P = Γ⁻¹``:

    P⁺ = a P + c HᵀH,    a = e^{−βΔt},  c = (1 − a)/β   (c = Δt when β = 0)

and by Sherman–Morrison–Woodbury, with ``s = c/a``, ``K = ΓHᵀ`` (p×n),
``S = I/s + HK`` (n×n) = ``LLᵀ``, ``W = K L⁻ᵀ``:

    Γ⁺ = (Γ − W Wᵀ) / a                                      — rank-n, O(n p²)

This never forms a p×p inverse or eigendecomposition per step and keeps Γ
symmetric positive definite for any data (it is the inverse of ``aP + cHᵀH``).

Bounds, cheaply and rigorously.  Two certificates ride along with Γ:
``ū ≥ λ_max(Γ)`` (``ū⁺ = ū/a``: the update subtracts a PSD term and scales by 1/a)
and ``ρ̄ ≥ λ_max(Γ⁻¹)`` (Weyl: ``ρ̄⁺ = a ρ̄ + c‖H‖_F²``), so ``λ_min(Γ) ≥ 1/ρ̄``.
While the certificates place Γ⁺ strictly inside ``(λ_Γ,min, λ_Γ,max)`` the update
is applied with no further work.  When they cannot, the candidate's extreme
eigenvalues are computed exactly (O(p³), rare; counted in ``exact_checks``),
which also re-tightens both certificates.  A candidate outside the bounds is not
applied, and from then on Γ is frozen — the "otherwise 0" branch of the law: the
trajectory has reached the boundary of the admissible set.

‖Γ‖ for β is tracked by one warm-started power-iteration step per update
(SPEC §3: within 0.3 % of the exact norm), capped by ``ū``.
"""
from __future__ import annotations

import math

import numpy as np


class LeastSquaresGain:
    """Γ(t) for the composite law.

    Parameters
    ----------
    gamma0 : float or (p, p) array
        Γ(t0) (a float means ``gamma0 · I``).
    beta0, kappa0 : float
        Maximum forgetting rate and the bound on ‖Γ‖.
    lambda_min, lambda_max : float
        Eigenvalue bounds λ_Γ,min < ‖Γ(t0)‖ < κ0 ≤ λ_Γ,max.
    """

    def __init__(self, p: int, gamma0, beta0: float, kappa0: float, lambda_min: float, lambda_max: float):
        self.p = int(p)
        self.beta0, self.kappa0 = float(beta0), float(kappa0)
        self.lambda_min, self.lambda_max = float(lambda_min), float(lambda_max)
        G0 = np.asarray(gamma0, dtype=float)
        self.Gamma0 = G0 * np.eye(self.p) if G0.ndim == 0 else G0.copy()
        if self.Gamma0.shape != (self.p, self.p):
            raise ValueError(f"Γ(0) must be ({self.p}, {self.p}), got {self.Gamma0.shape}")
        self.reset()

    def reset(self) -> None:
        self.Gamma = np.array(self.Gamma0, order="C")
        ev = np.linalg.eigvalsh(self.Gamma)
        if not (self.lambda_min < ev[0] and ev[-1] < self.kappa0 <= self.lambda_max):
            raise ValueError(
                f"Γ(0) eigenvalues [{ev[0]:.4g}, {ev[-1]:.4g}] must satisfy "
                f"λ_Γ,min={self.lambda_min:g} < λ_min, λ_max < κ0={self.kappa0:g} ≤ λ_Γ,max={self.lambda_max:g}")
        self.ub_max = float(ev[-1])          # certificate ū ≥ λ_max(Γ)
        self.ub_inv = float(1.0 / ev[0])     # certificate ρ̄ ≥ λ_max(Γ⁻¹)
        self.norm_est = float(ev[-1])
        self._v = np.full(self.p, 1.0 / math.sqrt(self.p))
        self.beta = self.forgetting(self.norm_est)
        self.frozen = False
        self.exact_checks = 0
        self.updates = 0

    def forgetting(self, norm: float) -> float:
        """β = β0 (1 − ‖Γ‖/κ0), floored at 0."""
        return max(0.0, self.beta0 * (1.0 - norm / self.kappa0))

    def matvec(self, v: np.ndarray) -> np.ndarray:
        return self.Gamma @ v

    def update(self, H: np.ndarray, dt: float) -> bool:
        """Advance Γ over ``dt`` with regressor ``H = Φ'`` (n×p). Returns True if applied."""
        if self.frozen:
            return False
        beta = self.beta = self.forgetting(self.norm_est)
        a = math.exp(-beta * dt)
        c = dt if beta * dt < 1e-12 else -math.expm1(-beta * dt) / beta
        s = c / a
        G = self.Gamma
        K = G @ H.T                                            # p×n
        S = H @ K
        S.flat[:: S.shape[0] + 1] += 1.0 / s
        L = np.linalg.cholesky(S)                              # S ≻ 0 since Γ ≻ 0
        W = K @ np.linalg.inv(L).T                             # K L⁻ᵀ (L is only n×n)
        ub_max = self.ub_max / a
        ub_inv = a * self.ub_inv + c * float(np.einsum("ij,ij->", H, H))
        candidate = None
        if not (ub_max < self.lambda_max and 1.0 / ub_inv > self.lambda_min):
            candidate = (G - W @ W.T) / a
            ev = np.linalg.eigvalsh(candidate)
            self.exact_checks += 1
            if not (self.lambda_min < ev[0] and ev[-1] < self.lambda_max):
                self.frozen = True
                return False
            ub_max, ub_inv = float(ev[-1]), float(1.0 / ev[0])
        if candidate is None:
            G -= W @ W.T
            G *= 1.0 / a
        else:
            G[...] = candidate
        self.ub_max, self.ub_inv = ub_max, ub_inv
        # One warm-started power-iteration step for ‖Γ‖ (lower estimate, capped by ū).
        w = G @ self._v
        nw = math.sqrt(float(w @ w))
        if nw > 0:
            self._v = w / nw
        self.norm_est = min(nw, self.ub_max)
        self.updates += 1
        return True

    def diagnostics(self) -> dict:
        return {"gamma_norm": self.norm_est, "gamma_min_lb": 1.0 / self.ub_inv, "beta": self.beta,
                "gamma_frozen": float(self.frozen)}
