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

One implementation (:func:`gain_step`, a numba kernel).  Γ is stored full and symmetric; the step
computes ``K = ΓHᵀ``, the n×n Cholesky factor of ``S``, ``W = K L⁻ᵀ``, writes ``Γ⁺`` in place and
leaves ``Γ⁺Hᵀ = (K − W (HW)ᵀ)/a`` (O(n²p)) for the θ̂ step, so that one needs no second O(n p²)
product.  ``fast=False`` runs the same kernel eagerly in Python (the reference engine).
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import eager, kernel

#: The gain's scalar state, one typed record (read and written by :func:`gain_step`).
GAIN_STATE = np.dtype([
    ("ub_max", "f8"),        # certificate ū ≥ λ_max(Γ)
    ("ub_inv", "f8"),        # certificate ρ̄ ≥ λ_max(Γ⁻¹)
    ("norm_est", "f8"),      # warm-started power-iteration estimate of ‖Γ‖ (capped by ū)
    ("beta", "f8"),          # β used by the last step
    ("frozen", "i8"),        # 1 once a candidate left the bounds: Γ is held ("otherwise 0")
    ("exact_checks", "i8"),  # exact eigenvalue checks made (certificates inconclusive)
    ("updates", "i8"),       # applied steps
    ("has_gain_ht", "i8"),   # 1 when ``GHt`` holds Γ⁺Hᵀ of the last step
])


@kernel
def forgetting(beta0, kappa0, norm):
    """β = β0 (1 − ‖Γ‖/κ0), floored at 0 (eq. (14))."""
    return max(0.0, beta0 * (1.0 - norm / kappa0))


@kernel
def cholesky_small(S, L):
    """``S = LLᵀ`` (n×n, lower ``L``); False when ``S`` is not positive definite."""
    n = S.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = S[i, j]
            for q in range(j):
                s -= L[i, q] * L[j, q]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@kernel
def cholesky_solve(L, b, z):
    """``z = (LLᵀ)⁻¹ b`` for the lower Cholesky factor ``L``."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for q in range(i):
            s -= L[i, q] * z[q]
        z[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = z[i]
        for q in range(i + 1, n):
            s -= L[q, i] * z[q]
        z[i] = s / L[i, i]


@kernel
def symv(G, v, out):
    """``out = Γ v`` (rows of the full symmetric Γ: contiguous dots)."""
    p = G.shape[0]
    for r in range(p):
        s = 0.0
        for c in range(p):
            s += G[r, c] * v[c]
        out[r] = s


@kernel
def gain_step(G, H, dt, beta0, kappa0, lam_min, lam_max, st, v, w, Kt, Wt, S, L, GHt):
    """One exact rank-n step of Γ (eq. (13)) with its certificates; returns True when applied.

    ``Kt``, ``Wt``, ``GHt`` (n×p), ``S``, ``L`` (n×n), ``w`` (p) are work buffers; ``v`` is the power
    iteration's vector; ``st`` the :data:`GAIN_STATE` record array.
    """
    s0 = st[0]
    s0["has_gain_ht"] = 0
    if s0["frozen"] != 0:
        return False
    n, p = H.shape
    beta = forgetting(beta0, kappa0, s0["norm_est"])
    s0["beta"] = beta
    a = math.exp(-beta * dt)
    c = dt if beta * dt < 1e-12 else -math.expm1(-beta * dt) / beta
    inv_s = a / c
    for i in range(n):                                   # Kᵀ = H Γ (Γ symmetric)
        symv(G, H[i], Kt[i])
    for i in range(n):                                   # S = I/s + HK
        for j in range(n):
            acc = 0.0
            for q in range(p):
                acc += H[i, q] * Kt[j, q]
            S[i, j] = acc
        S[i, i] += inv_s
    if not cholesky_small(S, L):
        raise ValueError("Γ update: S is not positive definite")
    for r in range(p):                                   # W = K L⁻ᵀ: L wᵣ = Kᵣ for each of the p rows
        for i in range(n):
            acc = Kt[i, r]
            for q in range(i):
                acc -= L[i, q] * Wt[q, r]
            Wt[i, r] = acc / L[i, i]
    hh = 0.0
    for i in range(n):
        for q in range(p):
            hh += H[i, q] * H[i, q]
    ub_max = s0["ub_max"] / a
    ub_inv = a * s0["ub_inv"] + c * hh
    inv_a = 1.0 / a
    if not (ub_max < lam_max and 1.0 / ub_inv > lam_min):
        # Certificates inconclusive (rare): exact extreme eigenvalues of the candidate.
        cand = np.empty((p, p))
        for r in range(p):
            for q in range(p):
                acc = G[r, q]
                for i in range(n):
                    acc -= Wt[i, r] * Wt[i, q]
                cand[r, q] = acc * inv_a
        ev = np.linalg.eigvalsh(cand)
        s0["exact_checks"] += 1
        if not (lam_min < ev[0] and ev[p - 1] < lam_max):
            s0["frozen"] = 1
            return False
        ub_max, ub_inv = ev[p - 1], 1.0 / ev[0]
        for r in range(p):
            for q in range(p):
                G[r, q] = cand[r, q]
    else:
        for r in range(p):                               # Γ⁺ = (Γ − WWᵀ)/a, in place, kept symmetric
            for q in range(r, p):
                acc = G[r, q]
                for i in range(n):
                    acc -= Wt[i, r] * Wt[i, q]
                acc *= inv_a
                G[r, q] = acc
                G[q, r] = acc
    s0["ub_max"] = ub_max
    s0["ub_inv"] = ub_inv
    for i in range(n):                                   # Γ⁺Hᵀ = (K − W (HW)ᵀ)/a, O(n²p)
        for j in range(n):
            acc = 0.0
            for q in range(p):
                acc += H[i, q] * Wt[j, q]
            S[i, j] = acc                                # S now holds HW
    for i in range(n):
        for q in range(p):
            acc = Kt[i, q]
            for j in range(n):
                acc -= Wt[j, q] * S[i, j]
            GHt[i, q] = acc * inv_a
    s0["has_gain_ht"] = 1
    symv(G, v, w)                                        # one warm-started power step for ‖Γ‖
    nw = 0.0
    for q in range(p):
        nw += w[q] * w[q]
    nw = math.sqrt(nw)
    if nw > 0:
        for q in range(p):
            v[q] = w[q] / nw
    s0["norm_est"] = min(nw, ub_max)
    s0["updates"] += 1
    return True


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
        Run :func:`gain_step` compiled (default); ``False`` runs the same kernel eagerly in Python.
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
        self.state = np.zeros(1, dtype=GAIN_STATE)
        self.reset()

    @property
    def Gamma(self) -> np.ndarray:
        """Γ as a full symmetric ``(p, p)`` array (the stored matrix itself, not a copy)."""
        return self._G

    @Gamma.setter
    def Gamma(self, value) -> None:
        self._G = np.array(value, dtype=float, order="C")

    def _field(name, kind):   # noqa: N805 — a property over one field of the state record
        def set_(self, value):
            self.state[0][name] = kind(value)
        return property(lambda self: kind(self.state[0][name]), set_,
                        doc=f"``{name}`` of the gain's state record (:data:`GAIN_STATE`).")

    ub_max = _field("ub_max", float)
    ub_inv = _field("ub_inv", float)
    norm_est = _field("norm_est", float)
    beta = _field("beta", float)
    exact_checks = _field("exact_checks", int)
    updates = _field("updates", int)
    frozen = _field("frozen", bool)
    del _field

    def reset(self) -> None:
        self.Gamma = self.Gamma0
        ev = (self._scalar0, self._scalar0) if self._scalar0 is not None else np.linalg.eigvalsh(self.Gamma)
        if not (self.lambda_min < ev[0] and ev[-1] < self.kappa0 <= self.lambda_max):
            raise ValueError(
                f"Γ(0) eigenvalues [{ev[0]:.4g}, {ev[-1]:.4g}] must satisfy "
                f"λ_Γ,min={self.lambda_min:g} < λ_min, λ_max < κ0={self.kappa0:g} ≤ λ_Γ,max={self.lambda_max:g}")
        st = self.state[0]
        st["ub_max"] = float(ev[-1])
        st["ub_inv"] = float(1.0 / ev[0])
        st["norm_est"] = float(ev[-1])
        st["beta"] = self.forgetting(float(ev[-1]))
        for key in ("frozen", "exact_checks", "updates", "has_gain_ht"):
            st[key] = 0
        self._v = np.full(self.p, 1.0 / math.sqrt(self.p))
        self._w = np.empty(self.p)
        self._n = None

    def _buffers(self, n: int):
        if self._n != n:
            self._Kt, self._Wt, self._GHt = (np.empty((n, self.p)) for _ in range(3))
            self._S, self._L = np.empty((n, n)), np.empty((n, n))
            self._n = n
        return self._Kt, self._Wt, self._S, self._L, self._GHt

    def forgetting(self, norm: float) -> float:
        """β = β0 (1 − ‖Γ‖/κ0), floored at 0."""
        return max(0.0, self.beta0 * (1.0 - norm / self.kappa0))

    def matvec(self, v: np.ndarray) -> np.ndarray:
        """``Γ v`` for a vector, or ``Γ V`` for a ``(p, k)`` array."""
        return self._G @ np.asarray(v, dtype=float)

    @property
    def last_gain_Ht(self) -> np.ndarray | None:
        """``Γ⁺Hᵀ`` (p×n) for the ``H`` of the last applied :meth:`update`, else None."""
        return self._GHt.T if self.state[0]["has_gain_ht"] else None

    @last_gain_Ht.setter
    def last_gain_Ht(self, value) -> None:
        if value is not None:
            raise ValueError("last_gain_Ht can only be cleared (set to None)")
        self.state[0]["has_gain_ht"] = 0

    def kernel_args(self, n: int) -> tuple:
        """What follows ``(G, H, dt)`` in :func:`gain_step` for an n-row regressor."""
        return (self.beta0, self.kappa0, self.lambda_min, self.lambda_max, self.state, self._v, self._w,
                *self._buffers(n))

    def update(self, H: np.ndarray, dt: float) -> bool:
        """Advance Γ over ``dt`` with regressor ``H = Φ'`` (n×p). Returns True if applied."""
        H = np.ascontiguousarray(H, dtype=float)
        step = gain_step if self.fast else eager(gain_step)
        return bool(step(self._G, H, float(dt), *self.kernel_args(H.shape[0])))

    def exact_eigenvalues(self) -> np.ndarray:
        """All eigenvalues of Γ, ascending, computed exactly (``eigvalsh``, O(p³)).

        For diagnostics (:class:`lbdnn.adaptation.diagnostics.ExcitationMonitor` calls it once per
        window, not per step); it changes nothing (the certificates and the trajectory are untouched).
        """
        return np.linalg.eigvalsh(self._G)

    def diagnostics(self) -> dict:
        return {"gamma_norm": self.norm_est, "gamma_min_lb": 1.0 / self.ub_inv, "beta": self.beta,
                "gamma_frozen": float(self.frozen)}
