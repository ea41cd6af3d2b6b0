"""The composite adaptation law — paper eq. (12) (``eq:adapt law``), with eq. (13) for Γ.

    dθ̂/dt = proj( −k_θ Γ(t) θ̂ + Γ(t) Φ'ᵀ(X, θ̂) (r + α3 E) ),      E = f̂ − Φ(X, θ̂)  (eq. (11))

Discrete form, once per control period Δt, with ``H = Φ'(X_k, θ̂_k)``:

    1. Γ_{k+1} = LS-update(Γ_k, H, Δt)                      (eq. (13), exact rank-n step)
    2. θ̂_{k+1} = θ̂_k + Δt · proj(Γ̃ (Hᵀ(r_k + α3 E_k) − k_θ θ̂_k)),
       Γ̃ = (Γ_{k+1}⁻¹ + Δt α3 HᵀH)⁻¹                         (semi-implicit in E, see below)
    3. θ̂_{k+1} ← radial clip onto ‖θ̂‖ ≤ θ̄ + ε          (discrete-time safeguard)

Why semi-implicit.  Near θ*, the prediction-error term is a gradient step on
½‖f̂ − Φ(X, θ̂)‖² with gain ``Δt α3 Γ``: the explicit step is stable only while
``Δt α3 λ_max(Γ HᵀH) < 2``.  Updating Γ first bounds ``Δt λ(Γ⁺HᵀH)``
by 1, not by 2/α3, so with α3 = 20 the explicit step still oscillates whenever a
new direction of Φ' is excited with ``‖Φ'‖² ≳ 5`` (seen on the two-link: bursts
of 8° error recurring through the run).  Treating ``E ≈ E_k − H δθ`` implicitly
gives ``(I + Δt α3 Γ⁺HᵀH) δθ = Δt Γ⁺ y``, i.e. the gain Γ̃ above, whose
contraction factor ``Δt α3 μ / (1 + Δt α3 μ) < 1`` is stable for every step size;
it is the same continuous-time law (it differs from the explicit step by O(Δt²)).
By Woodbury, ``Γ̃ v = Γ⁺v − K (I/(Δt α3) + H K)⁻¹ H Γ⁺ v`` with ``K = Γ⁺Hᵀ``: an
n×n solve on top of the O(n p²) work already done.

One implementation (:func:`composite_step`, a numba kernel): ``K = Γ⁺Hᵀ`` comes from the gain
step (:func:`~lbdnn.adaptation.least_squares.gain_step`, O(n²p)), so the θ̂ step costs one product
``Γ⁺y`` and an n×n Cholesky solve.  ``fast=False`` runs the same kernels eagerly in Python.

The authors' discretization of the same law, for reproducing their code, is another kernel
(:func:`composite_euler_step`, :class:`EulerCompositeAdaptation`): explicit Euler of Γ̇ with the exact
‖Γ‖₂ and no eigenvalue bounds, then ``θ̂ ← θ̂ + Δt proj(Γ⁺y)`` with the new Γ — explicit in E, so
stable only while ``Δt α3 λ_max(Γ⁺HᵀH) < 2``, and Γ⁺ itself can lose definiteness.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import DivergenceError, number_rule
from ..jit import eager, kernel
from ..watch import store, watched
from .inputs import law_inputs, theta_rule
from .least_squares import (EulerGain, LeastSquaresGain, cholesky_small, cholesky_solve, euler_gain_step,
                            gain_step, gamma_times, matvec, symv)
from .projection import BallProjection, euler_step_clipped, project_out, projection_weight


@kernel
def gamma_tilde_from(H, Kt, L, Gv, hv, z, out):
    """``out = Γ̃ v = Γ⁺v − K (I/(Δt α3) + HK)⁻¹ H Γ⁺ v`` from ``Gv = Γ⁺v`` (Woodbury; ``out`` may be ``Gv``);
    ``Kt = (Γ⁺Hᵀ)ᵀ``, ``L`` the Cholesky factor of the n×n matrix."""
    n, p = H.shape
    matvec(H, Gv, hv)
    cholesky_solve(L, hv, z)
    for q in range(p):                  # the sweeps run along p (vectorized), the terms in the same order
        out[q] = Gv[q]
    for i in range(n):
        zi, ki = z[i], Kt[i]
        for q in range(p):
            out[q] -= ki[q] * zi


@kernel
def adaptation_target(theta, H, r, E, alpha3, k_theta, y):
    """``y = Φ'ᵀ(r + α3 E) − k_θ θ̂``: the vector eq. (12) multiplies by Γ (both discretizations)."""
    n, p = H.shape
    for q in range(p):                  # the sweeps run along p (vectorized), the terms in the same order
        y[q] = 0.0
    for i in range(n):
        c, hi = r[i] + alpha3 * E[i], H[i]
        for q in range(p):
            y[q] += hi[q] * c
    for q in range(p):
        y[q] = y[q] - k_theta * theta[q]


@kernel
def composite_step(theta, G, H, r, E, dt, alpha3, k_theta, theta_bar, proj_den, radius,
                   beta0, kappa0, lam_min, lam_max, st, Kt, Wt, S, L, Gy, y, direction, Gg, hv, z):
    """Steps 1–3 of the module docstring (Γ first, then the semi-implicit θ̂ step, projection, clip).

    Returns True when the projection was active.  ``y``, ``direction``, ``Gg`` (p) and ``hv``, ``z`` (n)
    are work buffers; the rest as for :func:`~lbdnn.adaptation.least_squares.gain_step`.
    """
    n, p = H.shape
    adaptation_target(theta, H, r, E, alpha3, k_theta, y)
    gain_step(G, H, y, dt, beta0, kappa0, lam_min, lam_max, st, Kt, Wt, S, L, Gy)   # 1. Γ first
    for i in range(n):                                  # S = I/(Δt α3) + H K,  K = Γ⁺Hᵀ
        for m in range(n):
            acc = 0.0
            for q in range(p):
                acc += H[i, q] * Kt[m, q]
            S[i, m] = acc
        S[i, i] += 1.0 / (dt * alpha3)
    if not cholesky_small(S, L):
        raise ValueError("θ̂ step: I/(Δt α3) + HΓ⁺Hᵀ is not positive definite")
    gamma_tilde_from(H, Kt, L, Gy, hv, z, direction)
    weight = projection_weight(theta, direction, theta_bar, proj_den)
    if weight > 0.0:
        gamma_times(G, Wt, st, theta, Gg)
        gamma_tilde_from(H, Kt, L, Gg, hv, z, Gg)
        project_out(theta, direction, weight, Gg)
    euler_step_clipped(theta, direction, dt, radius)   # 2.–3.
    return weight > 0.0


@kernel
def composite_euler_step(theta, G, H, r, E, dt, alpha3, k_theta, theta_bar, proj_den, radius,
                         beta0, kappa0, st, Kt, ev, y, direction, Gg):
    """The authors' order: Γ by explicit Euler first (:func:`~lbdnn.adaptation.least_squares.euler_gain_step`),
    then ``θ̂ ← θ̂ + Δt proj(Γ⁺ (Hᵀ(r + α3 E) − k_θ θ̂))`` with the new Γ, and the radial clip.

    Returns ``(projection active, λ_min(Γ⁺))``; a λ_min ≤ 0 leaves θ̂ unchanged (the caller reports the
    divergence).  ``y``, ``direction``, ``Gg`` (p) are work buffers; ``ev`` receives Γ⁺'s eigenvalues.
    """
    adaptation_target(theta, H, r, E, alpha3, k_theta, y)
    lam_min = euler_gain_step(G, H, dt, beta0, kappa0, st, Kt, ev)
    if not lam_min > 0.0:
        return False, lam_min
    symv(G, y, direction)
    weight = projection_weight(theta, direction, theta_bar, proj_den)
    if weight > 0.0:
        symv(G, theta, Gg)
        project_out(theta, direction, weight, Gg)
    euler_step_clipped(theta, direction, dt, radius)
    return weight > 0.0, lam_min


class CompositeAdaptation:
    """θ̂ and Γ of the composite Lb-DNN."""

    uses_prediction_error = True
    # what the compiled step caches or reads at every sample (lbdnn.watch)
    # (the gains and θ̂ meet their rules when written: the compiled step reads them unchecked)
    alpha3 = watched("alpha3", rule=number_rule("adaptation.alpha3", allow_zero=True))
    k_theta = watched("k_theta", rule=number_rule("adaptation.k_theta", allow_zero=True))
    projection, gain = watched("projection"), watched("gain")
    theta = watched("theta", rule=theta_rule)

    def __init__(self, theta0: np.ndarray, gain: LeastSquaresGain, alpha3: float, k_theta: float,
                 projection: BallProjection, fast: bool = True):
        self.fast = bool(fast)
        self.theta0 = np.array(theta0, dtype=float)
        self.gain = gain
        self.alpha3 = float(alpha3)
        self.k_theta = float(k_theta)
        self.projection = projection
        p = self.theta0.size
        self._work = (np.empty(p), np.empty(p), np.empty(p))
        self.reset()

    def reset(self) -> None:
        store(self, theta=self.theta0.copy())     # θ̂(0) as built, past the rule for writes from outside
        self.gain.reset()

    def kernel_args(self, n: int) -> tuple:
        """What follows ``(θ, Γ, H, r, E, Δt)`` in :func:`composite_step` for an n-row regressor."""
        pr, g = self.projection, self.gain
        return (self.alpha3, self.k_theta, pr.theta_bar, pr._den, pr.radius, *g.kernel_args(n), *self._work,
                np.empty(n), np.empty(n))

    def update(self, dt: float, H: np.ndarray, r: np.ndarray, E: np.ndarray) -> None:
        dt, H, r, E = law_inputs(self.theta.size, dt, H, r, E)
        step = composite_step if self.fast else eager(composite_step)
        if step(self.theta, self.gain._G, H, r, E, dt, *self.kernel_args(H.shape[0])):
            self.projection.active_steps += 1

    def diagnostics(self) -> dict:
        return {"theta_norm": math.sqrt(self.theta.dot(self.theta)), **self.gain.diagnostics()}


class EulerCompositeAdaptation(CompositeAdaptation):
    """The composite law in the authors' discretization (``gains.adaptation_step = "euler"``).

    Parameters as for :class:`CompositeAdaptation`, with an :class:`~lbdnn.adaptation.least_squares.EulerGain`
    as ``gain``.  A step that leaves Γ not positive definite raises
    :class:`~lbdnn.errors.DivergenceError` naming the step (its time is unknown here: ``nan``, which the
    controller replaces by the sample's).
    """

    #: what a loss of definiteness is called in the error
    QUANTITY = 'λ_min(Γ) after the explicit-Euler Γ step (gains.adaptation_step = "euler")'

    def __init__(self, theta0, gain: EulerGain, alpha3, k_theta, projection, fast: bool = True):
        if not isinstance(gain, EulerGain):
            raise TypeError(f"the explicit-Euler composite law steps an EulerGain, got {type(gain).__name__}")
        super().__init__(theta0, gain, alpha3, k_theta, projection, fast)

    def kernel_args(self, n: int) -> tuple:
        """What follows ``(θ, Γ, H, r, E, Δt)`` in :func:`composite_euler_step` for an n-row regressor."""
        pr, g = self.projection, self.gain
        return (self.alpha3, self.k_theta, pr.theta_bar, pr._den, pr.radius, g.beta0, g.kappa0, g.state,
                g._buffers(n)[0], g._ev, *self._work)

    def update(self, dt: float, H: np.ndarray, r: np.ndarray, E: np.ndarray) -> None:
        dt, H, r, E = law_inputs(self.theta.size, dt, H, r, E)
        step = composite_euler_step if self.fast else eager(composite_euler_step)
        active, lam_min = step(self.theta, self.gain._G, H, r, E, dt, *self.kernel_args(H.shape[0]))
        if active:
            self.projection.active_steps += 1
        if not lam_min > 0.0:
            raise DivergenceError(math.nan, self.QUANTITY, float(lam_min), 0.0, rule="is not above the bound")
