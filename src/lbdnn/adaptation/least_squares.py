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

Fast path (``fast=True``, the default; docs/performance.md).  Γ is symmetric, so
only one triangle is kept current: the rank-n step is one in-place BLAS
``dsyrk`` (``Γ ← Γ/a − W Wᵀ/a``: one read and one write of half of Γ, no p×p
temporary) and every product with Γ is a ``dsymv`` that reads that triangle.
``K`` (≈ p×n) and ``W`` are kept so that the composite law gets
``Γ⁺Hᵀ = (K − W (H W)ᵀ)/a`` in O(n² p) instead of a second O(n p²) product.
:attr:`Gamma` mirrors the triangle into the full matrix when it is read.  The
reference path (``fast=False``) is the plain numpy transcription of the
equations above; both agree to rounding (tests/test_bench.py).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import blas, lapack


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
    fast : bool
        Use the BLAS fast path (one stored triangle, see the module docstring);
        ``False`` runs the plain reference transcription.
    """

    def __init__(self, p: int, gamma0, beta0: float, kappa0: float, lambda_min: float, lambda_max: float,
                 fast: bool = True):
        self.p = int(p)
        self.beta0, self.kappa0 = float(beta0), float(kappa0)
        self.lambda_min, self.lambda_max = float(lambda_min), float(lambda_max)
        self.fast = bool(fast)
        G0 = np.asarray(gamma0, dtype=float)
        self.Gamma0 = G0 * np.eye(self.p) if G0.ndim == 0 else G0.copy()
        # γ0·I has the known spectrum {γ0}: skip an O(p³) eigendecomposition at every reset.
        self._scalar0 = float(G0) if G0.ndim == 0 else None
        if self.Gamma0.shape != (self.p, self.p):
            raise ValueError(f"Γ(0) must be ({self.p}, {self.p}), got {self.Gamma0.shape}")
        self._lower = None   # indices of the strict lower triangle, built on first mirror
        self.reset()

    # ---- storage -----------------------------------------------------------------------
    # ``_G`` is C-ordered; ``_G.T`` is the same memory in Fortran order, which is what
    # BLAS sees.  The fast path keeps BLAS's lower triangle of ``_G.T`` — the upper
    # triangle of ``_G`` — current and lets the other one go stale (``_full = False``).

    @property
    def Gamma(self) -> np.ndarray:
        """Γ as a full symmetric ``(p, p)`` array (the stored matrix itself, not a copy)."""
        if not self._full:
            if self._lower is None:
                self._lower = np.tril_indices(self.p, -1)
            i, j = self._lower
            self._G[i, j] = self._G[j, i]
            self._full = True
        return self._G

    @Gamma.setter
    def Gamma(self, value) -> None:
        self._G = np.array(value, dtype=float, order="C")
        self._full = True

    def reset(self) -> None:
        self.Gamma = self.Gamma0
        ev = (self._scalar0, self._scalar0) if self._scalar0 is not None else np.linalg.eigvalsh(self.Gamma)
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
        #: ``Γ⁺Hᵀ`` for the ``H`` of the last :meth:`update` (fast path only; else None).
        self.last_gain_Ht = None
        self._w = np.empty(self.p)

    def forgetting(self, norm: float) -> float:
        """β = β0 (1 − ‖Γ‖/κ0), floored at 0."""
        return max(0.0, self.beta0 * (1.0 - norm / self.kappa0))

    def matvec(self, v: np.ndarray) -> np.ndarray:
        """``Γ v`` for a vector, or ``Γ V`` for a ``(p, k)`` array."""
        if not self.fast:
            return self.Gamma @ v
        v = np.asarray(v, dtype=float)
        GF = self._G.T
        if v.ndim == 1:
            return blas.dsymv(1.0, GF, v, lower=1)
        out = np.empty(v.shape, order="F")
        for i in range(v.shape[1]):                              # k symv: cheaper than dsymm here
            blas.dsymv(1.0, GF, v[:, i], lower=1, y=out[:, i], overwrite_y=1)
        return out

    def update(self, H: np.ndarray, dt: float) -> bool:
        """Advance Γ over ``dt`` with regressor ``H = Φ'`` (n×p). Returns True if applied."""
        self.last_gain_Ht = None
        if self.frozen:
            return False
        if not self.fast:
            return self._update_reference(H, dt)
        beta = self.beta = self.forgetting(self.norm_est)
        a = math.exp(-beta * dt)
        c = dt if beta * dt < 1e-12 else -math.expm1(-beta * dt) / beta
        s = c / a
        GF = self._G.T                                           # Fortran view: BLAS's "lower" = stored triangle
        n = H.shape[0]
        K = np.empty((self.p, n), order="F")                     # K = ΓHᵀ, one symv per row of H
        for i in range(n):
            blas.dsymv(1.0, GF, H[i], lower=1, y=K[:, i], overwrite_y=1)
        S = H @ K
        for i in range(n):                                       # S = I/s + HK (n×n: a loop beats .flat)
            S[i, i] += 1.0 / s
        L, info = lapack.dpotrf(S, lower=1)                      # S = LLᵀ ≻ 0 since Γ ≻ 0
        if info != 0:
            raise np.linalg.LinAlgError("Γ update: S is not positive definite")
        W = blas.dtrsm(1.0, L, K, side=1, lower=1, trans_a=1)   # W = K L⁻ᵀ (solve with n×n L)
        ub_max = self.ub_max / a
        ub_inv = a * self.ub_inv + c * float(np.vdot(H, H))
        if not (ub_max < self.lambda_max and 1.0 / ub_inv > self.lambda_min):
            # Certificates inconclusive (rare): exact extreme eigenvalues of the candidate.
            cand = self._G.copy()
            blas.dsyrk(-1.0 / a, W, beta=1.0 / a, c=cand.T, lower=1, overwrite_c=1)
            ev = np.linalg.eigvalsh(cand, UPLO="U")              # the stored triangle of C-ordered cand
            self.exact_checks += 1
            if not (self.lambda_min < ev[0] and ev[-1] < self.lambda_max):
                self.frozen = True
                return False
            ub_max, ub_inv = float(ev[-1]), float(1.0 / ev[0])
            self._G = cand
        else:
            # Γ⁺ = (Γ − WWᵀ)/a in place on the stored triangle.
            blas.dsyrk(-1.0 / a, W, beta=1.0 / a, c=GF, lower=1, overwrite_c=1)
        self._full = False
        self.ub_max, self.ub_inv = ub_max, ub_inv
        # Γ⁺Hᵀ = (K − W WᵀHᵀ)/a = (K − W (HW)ᵀ)/a: O(n²p), reused by the θ̂ step.
        self.last_gain_Ht = blas.dgemm(-1.0 / a, W, H @ W, beta=1.0 / a, c=K, trans_b=1, overwrite_c=1)
        self._power_step()
        self.updates += 1
        return True

    def _power_step(self) -> None:
        """One warm-started power-iteration step for ‖Γ‖ (lower estimate, capped by ū)."""
        w = blas.dsymv(1.0, self._G.T, self._v, lower=1, y=self._w, overwrite_y=1)
        nw = math.sqrt(float(w @ w))
        if nw > 0:
            self._v, self._w = w / nw, self._v               # reuse the old vector as the next buffer
        self.norm_est = min(nw, self.ub_max)

    def _update_reference(self, H: np.ndarray, dt: float) -> bool:
        """The reference transcription of the rank-n step (full Γ, plain numpy)."""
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

    def exact_eigenvalues(self) -> np.ndarray:
        """All eigenvalues of Γ, ascending, computed exactly (``eigvalsh``, O(p³)).

        For diagnostics (:class:`lbdnn.adaptation.diagnostics.ExcitationMonitor` calls it once per
        window, not per step).  Reads the stored triangle, so it works on either path without
        mirroring; it changes nothing (the certificates and the trajectory are untouched).
        """
        return np.linalg.eigvalsh(self._G, UPLO="U")

    def diagnostics(self) -> dict:
        return {"gamma_norm": self.norm_est, "gamma_min_lb": 1.0 / self.ub_inv, "beta": self.beta,
                "gamma_frozen": float(self.frozen)}
