"""The composite θ̂ step against two independent oracles.

1. Dense linear algebra: ``Γ⁺ = (aΓ⁻¹ + cHᵀH)⁻¹``, ``Γ̃ = (Γ⁺⁻¹ + Δt α3 HᵀH)⁻¹`` and
   ``θ̂⁺ = θ̂ + Δt Γ̃ (Hᵀ(r + α3 E) − k_θ θ̂)`` with explicit p×p inverses (the library never forms them).
2. The continuous law it discretizes, over one control period with the data held
   (``Φ`` linear in θ̂ around θ̂_k, so ``E(θ̂) = E_k − H (θ̂ − θ̂_k)``):

       dθ̂/dt = Γ (Hᵀ(r + α3 E(θ̂)) − k_θ θ̂),   dΓ/dt = βΓ − ΓHᵀHΓ,   β = β0 (1 − ‖Γ‖₂/κ0)

   integrated to high accuracy; the one-step (local) error of the discrete law must be O(Δt²).
"""
import numpy as np
from hypothesis import given, strategies as st
from scipy.integrate import solve_ivp

from lbdnn.adaptation import BallProjection, CompositeAdaptation, LeastSquaresGain


def _law(p, theta0, alpha3, k_theta, gamma0=1.0, beta0=10.0, kappa0=2.0, fast=True):
    gain = LeastSquaresGain(p, gamma0, beta0=beta0, kappa0=kappa0, lambda_min=1e-8, lambda_max=1e3, fast=fast)
    # θ̄ far outside the data: the projection is the identity, so the step is the bare law.
    return CompositeAdaptation(theta0, gain, alpha3, k_theta, BallProjection(1e9, 1.0), fast=fast)


@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 3), p=st.integers(2, 30),
       dt=st.sampled_from([1e-3, 0.01, 0.05]), alpha3=st.sampled_from([0.0, 1.0, 20.0, 80.0]),
       fast=st.booleans())
def test_theta_step_equals_dense_inverse_form(seed, n, p, dt, alpha3, fast):
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-0.5, 0.5, p)
    k_theta = 1e-4
    law = _law(p, theta, max(alpha3, 1e-12), k_theta, fast=fast)
    for _ in range(4):   # a few steps, so Γ is no longer a multiple of I
        G = law.gain.Gamma.copy()
        th = law.theta.copy()
        H = rng.normal(size=(n, p)) * rng.choice([0.1, 1.0, 5.0])
        r, E = rng.normal(size=n), rng.normal(size=n)
        beta = law.gain.forgetting(law.gain.ub_max)
        a = np.exp(-beta * dt)
        c = dt if beta == 0 else -np.expm1(-beta * dt) / beta
        G_plus = np.linalg.inv(a * np.linalg.inv(G) + c * H.T @ H)
        G_tilde = np.linalg.inv(np.linalg.inv(G_plus) + dt * max(alpha3, 1e-12) * H.T @ H)
        y = H.T @ (r + max(alpha3, 1e-12) * E) - k_theta * th
        expected = th + dt * G_tilde @ y
        law.update(dt, H, r, E)
        np.testing.assert_allclose(law.gain.Gamma, G_plus, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(law.theta, expected, rtol=1e-9, atol=1e-11 * max(1.0, np.abs(expected).max()))


def _continuous_step(theta0, G0, H, r, E0, alpha3, k_theta, beta0, kappa0, dt):
    """θ̂(Δt), Γ(Δt) of the continuous law with the data held, by a tight adaptive RK45."""
    p = theta0.size

    def rhs(_t, z):
        th, G = z[:p], z[p:].reshape(p, p)
        G = 0.5 * (G + G.T)
        E = E0 - H @ (th - theta0)
        beta = beta0 * (1.0 - np.linalg.norm(G, 2) / kappa0)
        dth = G @ (H.T @ (r + alpha3 * E) - k_theta * th)
        dG = beta * G - G @ H.T @ H @ G
        return np.concatenate((dth, dG.ravel()))

    sol = solve_ivp(rhs, (0.0, dt), np.concatenate((theta0, G0.ravel())), method="DOP853", rtol=1e-12, atol=1e-14)
    z = sol.y[:, -1]
    return z[:p], z[p:].reshape(p, p)


def test_theta_step_agrees_with_the_continuous_law_to_second_order():
    """Halving Δt divides the one-step error by ≈ 4 (local error O(Δt²) of a first-order method)."""
    rng = np.random.default_rng(7)
    n, p, alpha3, k_theta, beta0, kappa0 = 2, 9, 20.0, 1e-4, 10.0, 2.0
    theta0 = rng.uniform(-0.5, 0.5, p)
    # The asymptotic regime needs Δt α3 λ(ΓHᵀH) well below 1: with ‖H‖ ≈ 1 the stiff mode of α3 = 20
    # has a time constant of ≈ 30 ms, three control periods at the paper's Δt = 0.01 s.
    H = 0.3 * rng.normal(size=(n, p))
    r, E = rng.normal(size=n), rng.normal(size=n)
    errs = []
    dts = [0.01, 0.005, 0.0025, 0.00125]
    for dt in dts:
        law = _law(p, theta0, alpha3, k_theta, beta0=beta0, kappa0=kappa0)
        G0 = law.gain.Gamma.copy()
        law.update(dt, H, r, E)
        th_c, G_c = _continuous_step(theta0, G0, H, r, E, alpha3, k_theta, beta0, kappa0, dt)
        errs.append((np.linalg.norm(law.theta - th_c), np.linalg.norm(law.gain.Gamma - G_c)))
    for (e1, g1), (e2, g2) in zip(errs, errs[1:]):
        assert 3.0 < e1 / e2 < 5.0, errs     # θ̂: O(Δt²) locally
        assert 3.0 < g1 / g2 < 5.0, errs     # Γ: β held over the period is the only O(Δt²) term
    # and small in absolute terms at the paper's Δt (the step itself moves θ̂ by ≈ Δt ‖Γy‖)
    step = 0.01 * np.linalg.norm(H.T @ (r + alpha3 * E))
    assert errs[0][0] < 0.2 * step, (errs[0][0], step)
