"""Invariants of the adaptation laws, as properties."""
import numpy as np
import pytest
from hypothesis import given, strategies as st

from lbdnn.adaptation import BallProjection, CompositeAdaptation, LeastSquaresGain

floats = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


def check_gamma(gain):
    G = gain.Gamma
    np.testing.assert_allclose(G, G.T, rtol=0, atol=1e-12 * max(1.0, np.abs(G).max()))
    ev = np.linalg.eigvalsh(0.5 * (G + G.T))
    assert ev[0] > gain.lambda_min, ev[0]
    assert ev[-1] < gain.lambda_max, ev[-1]
    # the certificates are true bounds
    assert ev[-1] <= gain.ub_max * (1 + 1e-9)
    assert ev[0] >= (1.0 / gain.ub_inv) * (1 - 1e-9)


@given(seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([1e-3, 1.0, 10.0, 1e3, 1e6]),
       p=st.integers(3, 25), n=st.integers(1, 3), dt=st.sampled_from([1e-3, 0.01, 0.1]))   # β0Δt ≤ 1
def test_gamma_stays_spd_within_bounds(seed, scale, p, n, dt):
    rng = np.random.default_rng(seed)
    gain = LeastSquaresGain(p, 1.0, beta0=10.0, kappa0=2.0, lambda_min=1e-4, lambda_max=4.0)
    for k in range(60):
        # sometimes rank-deficient, sometimes huge: adversarial regressors
        H = rng.normal(size=(n, p)) * scale * (rng.random() < 0.8)
        if rng.random() < 0.3:
            H[:, : p // 2] = 0.0
        gain.update(H, dt)
        check_gamma(gain)


def test_plain_euler_of_gamma_dot_loses_definiteness_where_exact_update_does_not():
    """The adversarial case: Δt λ(Γ) ‖Φ'‖² > 1 makes Γ + Δt(βΓ − ΓΦ'ᵀΦ'Γ) indefinite."""
    p, dt = 6, 0.01
    H = np.zeros((1, p))
    H[0, 0] = 30.0   # Δt ‖H‖² = 9 > 1
    G = np.eye(p)
    G_euler = G + dt * (0.0 * G - G @ H.T @ H @ G)
    assert np.linalg.eigvalsh(G_euler)[0] < 0
    gain = LeastSquaresGain(p, 1.0, beta0=10.0, kappa0=2.0, lambda_min=1e-6, lambda_max=4.0)
    for _ in range(50):
        gain.update(H, dt)
        check_gamma(gain)


@given(seed=st.integers(0, 2**31 - 1), beta0=st.sampled_from([0.0, 1.0, 10.0]))
def test_update_equals_exact_inverse_form(seed, beta0):
    """Γ⁺ = (a Γ⁻¹ + c HᵀH)⁻¹ with a = e^{−βΔt}, c = (1−a)/β — the exact step of d/dt Γ⁻¹."""
    rng = np.random.default_rng(seed)
    p, dt = 8, 0.01
    gain = LeastSquaresGain(p, 1.0, beta0=max(beta0, 1e-9), kappa0=2.0, lambda_min=1e-6, lambda_max=4.0)
    for _ in range(5):
        H = rng.normal(size=(2, p))
        G = gain.Gamma.copy()
        beta = gain.forgetting(gain.ub_max)
        a = np.exp(-beta * dt)
        c = dt if beta == 0 else -np.expm1(-beta * dt) / beta
        expected = np.linalg.inv(a * np.linalg.inv(G) + c * H.T @ H)
        assert gain.update(H, dt)
        np.testing.assert_allclose(gain.Gamma, expected, rtol=1e-10, atol=1e-12)


@given(seed=st.integers(0, 2**31 - 1), beta0=st.sampled_from([1.0, 10.0]))
def test_gamma_follows_the_exact_inverse_form_across_a_renormalized_scale(seed, beta0):
    """Γ = σ·G with σ ← σ/a at each step: once σ passes 2⁶⁴ its exponent moves into G (:func:`renormalize`)
    and Γ still follows the oracle Γ⁺ = (a Γ⁻¹ + c HᵀH)⁻¹ — the same Γ stored with σ just below the threshold."""
    from lbdnn.adaptation.least_squares import RENORMALIZE_ABOVE

    rng = np.random.default_rng(seed)
    p, dt = 8, 0.01
    gain = LeastSquaresGain(p, 1.0, beta0=beta0, kappa0=2.0, lambda_min=1e-6, lambda_max=4.0)
    sigma = RENORMALIZE_ABOVE * (1.0 - 1e-12)
    gain._G /= sigma                                 # Γ = σ·G = I, as a long run could have stored it
    gain.state[0]["scale"] = sigma
    G = np.eye(p)
    for k in range(5):
        H = rng.normal(size=(2, p))
        beta = gain.forgetting(gain.ub_max)
        a = np.exp(-beta * dt)
        c = -np.expm1(-beta * dt) / beta
        assert gain.update(H, dt)
        G = np.linalg.inv(a * np.linalg.inv(G) + c * H.T @ H)
        np.testing.assert_allclose(gain.Gamma, G, rtol=1e-10, atol=1e-12)
        assert 1.0 <= gain.state[0]["scale"] < 4.0 * np.exp(beta0 * dt * (k + 1))   # renormalized at the first


@given(seed=st.integers(0, 2**31 - 1), exponent=st.sampled_from([0, 40, 63]))
def test_an_accepted_exact_check_with_a_scale_follows_the_exact_inverse_form(seed, exponent):
    """Certificates made inconclusive (ρ̄ so large that 1/ρ̄ < λ_Γ,min): the step computes the candidate's
    eigenvalues exactly and, inside the bounds, applies it — Γ, Γ⁺Hᵀ and Γ⁺y against the oracle
    Γ⁺ = (a Γ⁻¹ + c HᵀH)⁻¹, with Γ stored under a scale σ ≠ 1."""
    from lbdnn.adaptation.least_squares import gain_step

    rng = np.random.default_rng(seed)
    p, dt = 8, 0.01
    gain = LeastSquaresGain(p, 1.0, beta0=1.0, kappa0=2.0, lambda_min=1e-6, lambda_max=4.0)
    sigma = 1.37 * 2.0 ** exponent
    gain._G /= sigma                                 # Γ = σ·G = I
    gain.state[0]["scale"] = sigma
    G = np.eye(p)
    for k in range(4):
        H, y = rng.normal(size=(2, p)), rng.normal(size=p)
        gain.ub_inv = 1e12
        beta = gain.forgetting(gain.ub_max)
        a = np.exp(-beta * dt)
        c = -np.expm1(-beta * dt) / beta
        assert gain_step(gain._G, H, y, dt, *gain.kernel_args(2))
        assert gain.exact_checks == k + 1 and not gain.frozen
        G = np.linalg.inv(a * np.linalg.inv(G) + c * H.T @ H)
        np.testing.assert_allclose(gain.Gamma, G, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(gain.last_gain_Ht, G @ H.T, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(gain._Gy, G @ y, rtol=1e-10, atol=1e-12)


@given(seed=st.integers(0, 2**31 - 1), exponent=st.integers(0, 300), deferred=st.booleans())
def test_renormalizing_the_scale_leaves_gamma_bit_for_bit(seed, exponent, deferred):
    """Moving σ's exponent into the storage (powers of two: exact) changes no bit of Γ."""
    from lbdnn.adaptation.least_squares import GAIN_STATE, renormalize

    rng = np.random.default_rng(seed)
    p = int(rng.integers(1, 12))
    A = rng.standard_normal((p, p))
    G = (A @ A.T + np.eye(p)) * 2.0 ** -exponent
    Wt = rng.standard_normal((2, p)) * 0.1 * 2.0 ** (-exponent / 2)
    st_ = np.zeros(1, dtype=GAIN_STATE)
    st_[0]["deferred"], st_[0]["scale"] = int(deferred), 1.37 * 2.0 ** exponent
    gain = LeastSquaresGain(p, 1.0, beta0=1.0, kappa0=2.0, lambda_min=1e-9, lambda_max=4.0)
    gain._G, gain._Wt, gain.state = G, Wt, st_
    before = gain.Gamma
    renormalize(G, Wt, st_)
    assert 1.0 <= st_[0]["scale"] < 4.0
    np.testing.assert_array_equal(gain.Gamma, before)


def test_gamma_norm_stays_below_kappa_without_excitation():
    gain = LeastSquaresGain(10, 1.0, beta0=10.0, kappa0=2.0, lambda_min=1e-6, lambda_max=4.0)
    for _ in range(2000):
        gain.update(np.zeros((2, 10)), 0.01)
    ev = np.linalg.eigvalsh(gain.Gamma)
    assert 1.99 < ev[-1] < 2.0 + 1e-9
    # the certificate ū ≥ λ_max(Γ) (to the rounding of Γ's storage), tight here, below κ0
    assert ev[-1] <= gain.ub_max * (1 + 1e-12) and gain.ub_max < 2.0 and abs(gain.ub_max - ev[-1]) < 1e-9
    assert gain.diagnostics()["lambda_max_gamma_ub"] == gain.ub_max


@given(seed=st.integers(0, 2**31 - 1), p=st.integers(3, 25), n=st.integers(1, 3),
       dt=st.sampled_from([1e-3, 0.01, 0.05]), gamma0=st.sampled_from([0.1, 1.0, 1.99]),
       scale=st.sampled_from([0.0, 0.1, 1.0, 10.0]))
def test_forgetting_never_lets_the_norm_of_gamma_pass_kappa0(seed, p, n, dt, gamma0, scale):
    """β = β0 (1 − ū/κ0) with the certificate ū ≥ ‖Γ‖: while β0 Δt < 1, ‖Γ‖ ≤ ū < κ0 at every step (the
    bound the paper's proof assumes), whatever the regressor."""
    rng = np.random.default_rng(seed)
    gain = LeastSquaresGain(p, gamma0, beta0=10.0, kappa0=2.0, lambda_min=1e-9, lambda_max=4.0)
    for _ in range(150):
        H = rng.normal(size=(n, p)) * scale * (rng.random() < 0.5)
        gain.update(H, dt)
        top = np.linalg.eigvalsh(gain.Gamma)[-1]
        assert top <= gain.ub_max * (1 + 1e-12) and gain.ub_max < 2.0


def test_gamma_freezes_at_the_lower_bound():
    gain = LeastSquaresGain(4, 1.0, beta0=10.0, kappa0=2.0, lambda_min=0.05, lambda_max=4.0)
    H = np.array([[5.0, 0, 0, 0]])
    applied = [gain.update(H, 0.01) for _ in range(200)]
    assert not all(applied) and gain.frozen
    G = gain.Gamma.copy()
    gain.update(np.ones((1, 4)), 0.01)
    np.testing.assert_array_equal(G, gain.Gamma)   # frozen: "otherwise 0"
    check_gamma(gain)


@given(seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([0.1, 10.0, 1e4]),
       theta_bar=st.floats(0.5, 20.0))
def test_projection_keeps_theta_in_ball(seed, scale, theta_bar):
    rng = np.random.default_rng(seed)
    p = 12
    proj = BallProjection(theta_bar, 0.5)
    gain = LeastSquaresGain(p, 1.0, beta0=10.0, kappa0=2.0, lambda_min=1e-6, lambda_max=4.0)
    theta0 = rng.normal(size=p)
    theta0 *= 0.9 * theta_bar / np.linalg.norm(theta0)
    law = CompositeAdaptation(theta0, gain, alpha3=20.0, k_theta=0.0, projection=proj)
    for _ in range(100):
        H = rng.normal(size=(2, p)) * scale
        law.update(0.01, H, rng.normal(size=2) * scale, rng.normal(size=2) * scale)
        assert np.linalg.norm(law.theta) <= theta_bar + 0.5 + 1e-9
        assert np.all(np.isfinite(law.theta))


def test_projection_is_identity_inside_and_for_inward_directions():
    proj = BallProjection(2.0, 0.5)
    th = np.array([3.0, 0.0])    # in the boundary layer
    d = np.array([-1.0, 1.0])
    out = proj.apply(th, d.copy(), lambda v: v)
    np.testing.assert_array_equal(out, d)   # points inward
    out = proj.apply(np.array([0.5, 0.0]), np.array([10.0, 0.0]), lambda v: v)
    np.testing.assert_array_equal(out, [10.0, 0.0])   # strictly inside
    out = proj.apply(np.array([2.5, 0.0]), np.array([1.0, 1.0]), lambda v: v)
    assert out[0] <= 1.0 and out[1] == 1.0   # outward component removed progressively


def test_invalid_gamma0_rejected():
    with pytest.raises(ValueError, match="κ0"):
        LeastSquaresGain(3, 3.0, beta0=1.0, kappa0=2.0, lambda_min=1e-3, lambda_max=4.0)


def _pass_inputs(n, p, seed):
    """``(G, Wt, H, y)`` of one Γ pass: Γ exactly symmetric positive definite (as Γ is kept), an n-row W
    and H, the vector."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((p, p))
    G = A @ A.T / p + np.eye(p)
    G = 0.5 * (G + G.T)
    Wt, H = rng.standard_normal((n, p)) * 0.1, rng.standard_normal((n, p))
    return G, Wt, H, rng.standard_normal(p)


@pytest.mark.parametrize("n,p", [(2, 157), (2, 10), (2, 3), (2, 12), (2, 1), (2, 2), (2, 5), (2, 7), (1, 9), (3, 14), (4, 11), (4, 2), (5, 8),
                                 (4, 700), (5, 1), (5, 29), (6, 21), (6, 221), (6, 20), (6, 1), (7, 30), (7, 1), (7, 237), (8, 19),
                                 (9, 40), (12, 50), (13, 17), (14, 1), (20, 33)])
@pytest.mark.parametrize("deferred", [True, False])
def test_gamma_pass_kernel_against_numpy(n, p, deferred):
    """The single pass over Γ's storage: deferred update written, then GHᵀ and Gy of the updated G (any n, any
    p mod 4)."""
    from lbdnn.adaptation.least_squares import gamma_pass

    G, Wt, H, y = _pass_inputs(n, p, p + 10 * n)
    G_ref = G - Wt.T @ Wt if deferred else G.copy()
    Kt, Gy = np.empty((n, p)), np.empty(p)
    Gk, Wk = G.copy(), Wt.copy()
    gamma_pass(Gk, Wk, deferred, H, y, Kt, Gy)
    for what, got, want in (("Γ after the pass", Gk, G_ref), ("K", Kt, (G_ref @ H.T).T), ("Γy", Gy, G_ref @ y)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * max(1.0, float(np.abs(want).max())), err_msg=what)
    # the pass keeps Γ exactly symmetric, and writes the same Γ as materialize (the order both share)
    assert np.array_equal(Gk, Gk.T)
    if deferred:
        from lbdnn.adaptation.least_squares import GAIN_STATE, materialize

        st = np.zeros(1, dtype=GAIN_STATE)
        st[0]["deferred"], st[0]["scale"] = 1, 1.0 / 0.97
        Gm = G.copy()
        materialize(Gm, Wt.copy(), st)
        np.testing.assert_array_equal(Gm, Gk)


@pytest.mark.parametrize("p", [1, 2, 3, 20, 21, 221])
def test_both_n6_sweeps_write_the_same_gamma(p):
    """The n = 6 pass's two variants (two rows of Γ per sweep with AVX-512's registers, else one; the machine
    picks one, this test runs both) write the same Γ bit for bit and the same products to rounding, odd p
    included."""
    from lbdnn.adaptation.least_squares import gamma_pass6_one_row, gamma_pass6_two_rows

    G, Wt, H, y = _pass_inputs(6, p, p)
    outs = []
    for sweep in (gamma_pass6_one_row, gamma_pass6_two_rows):
        Gk, Kt, Gy = G.copy(), np.empty((6, p)), np.empty(p)
        sweep(Gk, Wt, H, y, Kt, Gy, 0, p, p)
        outs.append((Gk, Kt, Gy))
    G_ref = G - Wt.T @ Wt
    np.testing.assert_allclose(outs[0][1], (G_ref @ H.T).T, rtol=0, atol=1e-12 * np.abs(G_ref @ H.T).max())
    for a, b in zip(*outs):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-14 * max(1.0, float(np.abs(a).max())))
    assert np.array_equal(outs[0][0], outs[1][0])


@pytest.mark.parametrize("p", [1, 2, 3, 4, 5, 6, 7, 9, 157, 158, 513, 515])
def test_both_n2_sweeps_write_the_same_gamma(p):
    """The n = 2 pass's two variants (four rows of Γ per sweep for a large Γ with AVX-512's registers, else two; the
    machine and p pick one, this test runs both) write the same Γ bit for bit and the same products to
    rounding, for every p mod 4 (the last rows repeated)."""
    from lbdnn.adaptation.least_squares import gamma_pass2_four_rows, gamma_pass2_two_rows

    G, Wt, H, y = _pass_inputs(2, p, p)
    G_ref = G - Wt.T @ Wt
    outs = []
    for sweep in (gamma_pass2_two_rows, gamma_pass2_four_rows):
        Gk, Kt, Gy = G.copy(), np.empty((2, p)), np.empty(p)
        sweep(Gk, Wt, H, y, Kt, Gy, 0, p, p)
        for got, want in ((Kt, (G_ref @ H.T).T), (Gy, G_ref @ y)):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * max(1.0, float(np.abs(want).max())))
        outs.append(Gk)
    assert np.array_equal(outs[0], outs[1]) and np.array_equal(outs[0], outs[0].T)


@pytest.mark.parametrize("p", [1, 7, 8, 9, 15, 16, 17, 157, 221, 224])
@pytest.mark.parametrize("n", [1, 2, 3, 6, 7])
def test_blocked_pass_writes_the_same_gamma_as_whole_rows(n, p):
    """The pass in blocks (the last ``p mod b`` rows whole, the rest over whole vectors of columns, their last
    columns copied from the symmetric rows) writes Γ bit for bit as sweeping every row whole, and the same
    products to rounding — for each sweep variant and both blocks b (AVX2's 4, AVX-512's 8), whichever the
    machine picks."""
    from lbdnn.adaptation import least_squares as ls

    G, Wt, H, y = _pass_inputs(n, p, 3 * p + n)
    sweeps = {1: (ls.gamma_pass1_two_rows,), 2: (ls.gamma_pass2_two_rows, ls.gamma_pass2_four_rows),
              3: (ls.gamma_pass3_two_rows,), 6: (ls.gamma_pass6_one_row, ls.gamma_pass6_two_rows),
              7: (ls.gamma_pass7_one_row,)}[n]
    assert ls.VECTOR_BLOCK in (4, 8)
    for sweep, m in ((sw, p - p % b) for sw in sweeps for b in (4, 8)):
        whole = [G.copy(), np.empty((n, p)), np.empty(p)]
        sweep(whole[0], Wt, H, y, *whole[1:], 0, p, p)
        blocked = [G.copy(), np.empty((n, p)), np.empty(p)]
        sweep(blocked[0], Wt, H, y, *blocked[1:], m, p, p)
        sweep(blocked[0], Wt, H, y, *blocked[1:], 0, m, m)
        ls.tail_columns(blocked[0], H, y, *blocked[1:], m)
        assert np.array_equal(whole[0], blocked[0]), sweep.__name__
        for a, b in zip(whole[1:], blocked[1:]):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-13 * max(1.0, float(np.abs(a).max())))


@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 45), spread=st.sampled_from([1.0, 1e3, 1e8]),
       zeros=st.floats(0.0, 0.5))
def test_tridiagonal_extremes_count_and_eigenvector_match_lapack(seed, m, spread, zeros):
    """A tridiagonal matrix's extremes by multisection of Sturm counts (:func:`tridiagonal_extremes`) and the
    count above a threshold (:func:`count_above`) are LAPACK's to rounding, and inverse iteration
    (:func:`tridiagonal_eigenvector`) gives a unit vector whose residual ``‖Ts − θs‖`` is at rounding level —
    also with some off-diagonal entries exactly 0 (a split matrix: repeated and clustered eigenvalues)."""
    from lbdnn.adaptation.tridiagonal import count_above, tridiagonal_eigenvector, tridiagonal_extremes

    rng = np.random.default_rng(seed)
    alpha = rng.uniform(0.0, 1.0, m) * np.exp(rng.uniform(0.0, np.log(spread), m))
    beta = rng.standard_normal(m) * np.sqrt(alpha.max())
    beta[rng.random(m) < zeros] = 0.0
    beta[m - 1] = 0.0                               # not part of the matrix
    T = np.diag(alpha) + np.diag(beta[: m - 1], 1) + np.diag(beta[: m - 1], -1)
    ev = np.linalg.eigvalsh(T)
    norm = np.abs(ev).max()
    lo, hi = tridiagonal_extremes(alpha, beta, m)
    assert abs(lo - ev[0]) <= 1e-13 * norm and abs(hi - ev[-1]) <= 1e-13 * norm
    no_lo, top = tridiagonal_extremes(alpha, beta, m, False)     # λ_max alone, every point on it
    assert np.isnan(no_lo) and abs(top - ev[-1]) <= 1e-13 * norm
    for x in (ev[0] - 1.0, ev[m // 2] * (1 + 1e-6) + 1e-9 * norm, ev[-1] + 1.0):
        assert count_above(alpha, beta, m, x) == np.count_nonzero(ev > x)
    s = np.empty(m)
    tridiagonal_eigenvector(alpha, beta, m, lo, s)
    assert np.linalg.norm(s) == pytest.approx(1.0, rel=1e-12)
    assert np.linalg.norm(T @ s - lo * s) <= 1e-10 * norm


def test_non_finite_matrices_give_nan_extremes_not_a_hang():
    """NaN or ±inf in a tridiagonal matrix, or in Γ, give NaN extremes at once (a bracket of NaN never narrows:
    without the check the bisection would loop forever on the diagnostics thread)."""
    from lbdnn.adaptation.least_squares import GAIN_STATE, gamma_extremes
    from lbdnn.adaptation.tridiagonal import tridiagonal_extremes

    for bad in (np.nan, np.inf, -np.inf):
        d, e = np.array([1.0, bad, 2.0]), np.array([0.5, 0.1, 0.0])
        for lowest in (True, False):
            assert all(np.isnan(tridiagonal_extremes(d, e, 3, lowest)))
        d, e = np.array([1.0, 3.0, 2.0]), np.array([bad, 0.1, 0.0])
        for lowest in (True, False):
            assert all(np.isnan(tridiagonal_extremes(d, e, 3, lowest)))
    G = np.eye(5)
    G[2, 3] = G[3, 2] = np.nan
    st_ = np.zeros(1, dtype=GAIN_STATE)
    st_[0]["scale"] = 1.0
    lo, hi = gamma_extremes(G, np.zeros((2, 5)), st_, np.ones(5), np.ones(5), 40, np.zeros((0, 5)))
    assert np.isnan(lo)


@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 70), rank=st.integers(0, 80),
       kind=st.sampled_from(["gram", "indefinite", "diagonal"]))
def test_householder_tridiagonalization_keeps_the_spectrum(seed, n, rank, kind):
    """:func:`tridiagonalize` (the excitation window's reduction): the tridiagonal matrix has the
    eigenvalues of the symmetric input to rounding — Gram matrices of any rank (0 included), indefinite
    ones, and diagonal ones (every step without a reflection)."""
    import scipy.linalg

    from lbdnn.adaptation.tridiagonal import tridiagonalize

    rng = np.random.default_rng(seed)
    if kind == "gram":
        Z = rng.standard_normal((rank, n)) * np.exp(rng.uniform(-8.0, 0.0, n))
        A = Z.T @ Z
    elif kind == "indefinite":
        A = rng.standard_normal((n, n))
        A = A + A.T
    else:
        A = np.diag(rng.standard_normal(n))
    ev = np.linalg.eigvalsh(A)
    d, e = np.empty(n), np.zeros(n)
    tridiagonalize(A.copy(), d, e, np.zeros(n), np.zeros(n), np.empty(n))
    evt = scipy.linalg.eigvalsh_tridiagonal(d, e[: n - 1]) if n > 1 else d
    scale = max(np.abs(ev).max(), 1e-300)
    assert np.abs(evt - ev).max() <= 1e-13 * scale * max(1.0, np.sqrt(n))


def _low_rank_rows(rng, m, length, rank, decay):
    """``m × length`` rows of numerical rank about ``rank``: singular values falling by ``decay`` per
    direction, then a tail at rounding level — what an excitation window looks like."""
    r = min(rank, m, length)
    U = np.linalg.qr(rng.standard_normal((m, max(r, 1))))[0][:, :r]
    V = np.linalg.qr(rng.standard_normal((length, max(r, 1))))[0][:, :r]
    X = (U * decay ** -np.arange(r)) @ V.T
    return X + 1e-17 * rng.standard_normal((m, length))


@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 60), length=st.integers(1, 90),
       rank=st.integers(0, 25), decay=st.sampled_from([1.0, 1.5, 4.0]),
       kmax=st.integers(0, 60), rel_tol=st.sampled_from([1e-14, 1e-10, 1e-3]))
def test_pivoted_cholesky_of_a_gram_matrix_bounds_its_rest(seed, m, length, rank, decay, kmax, rel_tol):
    """:func:`gram_pivoted_cholesky` (the excitation window's low-rank part): with ``k ≥ 0`` pivots,
    ``A = XXᵀ = L₁L₁ᵀ + S`` with ``S`` semidefinite and ``trace S ≤ rel_tol · max A_ii`` (to rounding; the
    trace returned), so ``L₁ᵀL₁``'s eigenvalues are ``A``'s top ones from below to within ``trace S``; −1
    exactly when the ``kmax`` pivots allowed cannot get there."""
    from lbdnn.adaptation.pivoted_cholesky import gram_pivoted_cholesky

    rng = np.random.default_rng(seed)
    X = _low_rank_rows(rng, m, length, rank, decay) * 10.0 ** rng.uniform(-3, 3)
    A = X @ X.T
    tr, big = np.trace(A), np.diag(A).max()
    Lt = np.full((min(kmax, m), m), np.nan)
    k, rest = gram_pivoted_cholesky(X, Lt, np.empty(m), rel_tol)
    rounding = 1e-13 * tr + 1e-300
    if k == -1:         # kmax pivots would not be enough (or were judged so): it stopped above the tolerance
        assert rest > rel_tol * big
        return
    assert 0 <= k <= min(kmax, m)
    L1 = Lt[:k].T
    S = A - L1 @ L1.T
    evS = np.linalg.eigvalsh(S)
    assert evS.min() >= -rounding                                   # S ⪰ 0, to rounding
    assert np.trace(S) <= rel_tol * big + rounding
    assert abs(rest - np.trace(S)) <= rounding
    ev = np.linalg.eigvalsh(A)[::-1]
    evL = np.sort(np.linalg.eigvalsh(L1.T @ L1))[::-1] if k else np.zeros(0)
    assert np.all(evL <= ev[:k] + rounding)                         # Weyl: from below …
    assert np.all(ev[:k] <= evL + np.trace(S) + rounding)           # … to within trace S
    assert np.all(ev[k:] <= np.trace(S) + rounding)                 # the rest: at most trace S


def test_pivoted_cholesky_reports_non_finite_rows():
    from lbdnn.adaptation.pivoted_cholesky import gram_pivoted_cholesky

    for bad in (np.nan, np.inf, 1e200):          # 1e200² overflows: no finite trace either
        X = np.ones((4, 6))
        X[2, 3] = bad
        assert gram_pivoted_cholesky(X, np.empty((4, 4)), np.empty(4), 1e-14)[0] == -2


@given(seed=st.integers(0, 2**31 - 1), rows=st.integers(1, 80), p=st.integers(1, 70),
       rank=st.integers(0, 80), decay=st.sampled_from([1.0, 1.3, 3.0]))
def test_window_reduction_has_the_window_spectrum(seed, rows, p, rank, decay):
    """:func:`window_tridiagonal`: the whole spectrum of ``ZᵀZ`` — by the low-rank route (a tridiagonal
    matrix of the rank found, the rest zeros: every eigenvalue within the ``trace S`` it reports, λ_max to
    rounding) or by the whole Gram matrix (exact: resolution 0, or a window of high rank) — and the values
    logged from it: λ_max to rounding, the count above the threshold exactly (``eigvalsh``'s, unless an
    eigenvalue sits at the threshold within rounding)."""
    from lbdnn.adaptation.diagnostics import (LOW_RANK_RESOLUTION, _full_spectrum, _window_tridiagonal,
                                              _window_values)

    rng = np.random.default_rng(seed)
    Z = _low_rank_rows(rng, rows, p, rank, decay)
    W = Z.T @ Z
    ev = np.linalg.eigvalsh(W)
    rounding = 1e-13 * max(ev[-1], 1e-300) * np.sqrt(p)
    padded = np.vstack([Z, np.full((3, p), np.nan)])                 # rows past `rows`: never read
    for resolution in (0.0, LOW_RANK_RESOLUTION * 1e-6, 1e-3):
        tri = _window_tridiagonal(padded, rows, p, resolution)
        assert tri[3] is False
        rest = tri[5]
        big = np.diag(W if rows >= p else Z @ Z.T).max()                # of the smaller Gram matrix
        assert (rest == 0.0) if resolution == 0.0 else (rest <= resolution * big + rounding)
        got = _full_spectrum(tri)
        assert got.shape == (p,)
        assert np.all(got <= ev + rounding) and np.all(ev <= got + rest + rounding)
        top = max(got[-1], tri[4])                                   # a lower bound, second order in rest
        assert ev[-1] - min(rest, rest ** 2 / max(ev[-1], 1e-300)) - rounding <= top <= ev[-1] + rounding
    out = _window_values(padded, rows, p, 1e-6, None)
    assert out["excitation_max"] == pytest.approx(ev[-1], rel=1e-12, abs=1e-300)
    near = np.abs(ev - 1e-6 * ev[-1]) <= 1e-12 * ev[-1]
    if not near.any():
        assert out["excitation_rank"] == np.count_nonzero(ev > 1e-6 * ev[-1])


def test_window_values_decide_an_eigenvalue_at_the_threshold_exactly(monkeypatch):
    """An eigenvalue of W within the low-rank part's resolution of the rank threshold is counted by the
    exact route (the whole W reduced), on the side of the threshold it really is."""
    import lbdnn.adaptation.diagnostics as diag

    rng = np.random.default_rng(4)
    p = 30
    for side in (+1, -1):
        ev = np.concatenate(([1.0, 0.3, 1e-3], [1e-6 * (1 + side * 1e-7)], 1e-9 * rng.random(3), np.zeros(p - 7)))
        U = np.linalg.qr(rng.standard_normal((60, p)))[0]
        V = np.linalg.qr(rng.standard_normal((p, p)))[0]
        Z = (U * np.sqrt(ev)) @ V.T
        calls = []
        real = diag._window_tridiagonal
        monkeypatch.setattr(diag, "_window_tridiagonal", lambda *a: calls.append(a[-1]) or real(*a))
        out = diag._window_values(Z, 60, p, 1e-6, None)
        monkeypatch.undo()
        lam = np.linalg.eigvalsh(Z.T @ Z)
        assert calls == [diag.LOW_RANK_RESOLUTION * 1e-6, 0.0]         # ambiguous, then exact
        assert out["excitation_rank"] == np.count_nonzero(lam > 1e-6 * lam[-1]) == (4 if side > 0 else 3)


@given(seed=st.integers(0, 2**31 - 1), p=st.integers(1, 300))
def test_symv_upper_reads_the_upper_triangle_only(seed, p):
    """:func:`symv_upper` (Γ's products in the large Lanczos): ``A v`` of the symmetric matrix its upper
    triangle stands for, whatever the lower triangle holds (NaN here)."""
    from lbdnn.adaptation.least_squares import symv_upper

    rng = np.random.default_rng(seed)
    A = rng.standard_normal((p, p))
    S = np.triu(A) + np.triu(A, 1).T
    A[np.tril_indices(p, -1)] = np.nan
    v, out = rng.standard_normal(p), np.empty(p)
    symv_upper(A, v, out)
    np.testing.assert_allclose(out, S @ v, rtol=0, atol=1e-12 * (np.abs(S).sum(axis=1).max() * np.abs(v).max()))


@given(seed=st.integers(0, 2**31 - 1), p=st.one_of(st.integers(1, 40), st.integers(445, 455)),
       steps=st.integers(1, 20), r=st.integers(1, 20), spread=st.sampled_from([1.0, 1e3, 1e6]),
       kind=st.sampled_from(["random", "bottom", "dependent", "zero"]), deferred=st.booleans(), top=st.booleans())
def test_lanczos_extremes_with_more_directions_lie_in_the_spectrum(seed, p, steps, r, spread, kind, deferred, top):
    """:func:`gamma_extremes` with directions ``B`` beside the Krylov vectors (the excitation window's): the
    Rayleigh–Ritz values still lie inside Γ's spectrum, whatever ``B`` holds — random rows, rows that
    contain Γ's lowest eigenvector (then λ_min is found to rounding), rows dependent on each other or
    zero — and, given Γ's top eigenvector as the top vector ``xt``, λ_max is found to rounding; both
    vectors for the next call come back unit-norm."""
    from lbdnn.adaptation.least_squares import GAIN_STATE, gamma_extremes

    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((p, p)))
    lam = np.sort(np.exp(rng.uniform(0.0, np.log(spread), p)) * 1e-3)
    G = 0.5 * ((Q * lam) @ Q.T + ((Q * lam) @ Q.T).T)
    Wt = rng.standard_normal((2, p)) * 1e-2 * np.sqrt(lam.min())
    st_ = np.zeros(1, dtype=GAIN_STATE)
    st_[0]["deferred"], st_[0]["scale"] = int(deferred), 1.0 / 0.99        # Γ = σ·(G − W̃W̃ᵀ), σ = 1/0.99
    Gamma = ((G - Wt.T @ Wt) if deferred else G) / 0.99
    ev, V = np.linalg.eigh(0.5 * (Gamma + Gamma.T))
    B = rng.standard_normal((r, p))
    if kind == "bottom":
        B[0] = V[:, 0] * 3.0
    elif kind == "dependent":
        B[r // 2:] = B[: r - r // 2] * 2.0
    elif kind == "zero":
        B[:] = 0.0
    x = rng.standard_normal(p)
    xt = V[:, -1] * 2.0 if top else rng.standard_normal(p)
    lo, hi = gamma_extremes(G.copy(), Wt.copy(), st_.copy(), x, xt, steps, B)
    tol = 1e-10 * ev[-1]
    assert ev[0] - tol <= lo <= hi <= ev[-1] + tol
    if kind == "bottom":
        assert abs(lo - ev[0]) <= 1e-9 * ev[-1]
    if top:                       # the top vector given: λ_max found to rounding
        assert abs(hi - ev[-1]) <= 1e-9 * ev[-1]
    assert np.linalg.norm(x) == pytest.approx(1.0, rel=1e-8)
    assert np.linalg.norm(xt) == pytest.approx(1.0, rel=1e-8)


@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 40), kind=st.sampled_from(["dense", "banded", "tiny tail"]))
def test_reflect_back_gives_the_reduction_s_orthogonal_q(seed, m, kind):
    """The reflectors :func:`tridiagonalize` leaves in ``A`` make an orthogonal ``Q`` (:func:`reflect_back` of
    the unit vectors) with ``QᵀAQ = T`` — also where steps reflect nothing (a banded ``A``: rows already
    tridiagonal) or a row's tail is far below its first entry (a reflector ``v ≈ e₁``, ``τ ≈ 2``)."""
    from lbdnn.adaptation.tridiagonal import reflect_back, tridiagonalize

    rng = np.random.default_rng(seed)
    A = rng.standard_normal((m, m))
    A = A + A.T
    if kind == "banded":
        A[np.abs(np.subtract.outer(np.arange(m), np.arange(m))) > 1 + int(rng.integers(0, 3))] = 0.0
    elif kind == "tiny tail":
        A[np.abs(np.subtract.outer(np.arange(m), np.arange(m))) > 1] *= 1e-9
    d, e = np.empty(m), np.zeros(m)
    R = A.copy()
    tridiagonalize(R, d, e, np.zeros(m), np.zeros(m), np.empty(m))
    Q = np.empty((m, m))
    for j in range(m):
        x = np.zeros(m)
        x[j] = 1.0
        reflect_back(R, x)
        Q[:, j] = x
    T = np.diag(d) + np.diag(e[: m - 1], 1) + np.diag(e[: m - 1], -1)
    scale = max(1.0, np.abs(A).max())
    np.testing.assert_allclose(Q.T @ Q, np.eye(m), rtol=0, atol=1e-13 * m)
    np.testing.assert_allclose(Q.T @ A @ Q, T, rtol=0, atol=1e-13 * m * scale)


def test_dense_extremes_match_lapack():
    """:func:`_dense_extremes` (the Ritz matrix's λ_min, λ_max and their vectors), against ``eigh``."""
    from lbdnn.adaptation.least_squares import _dense_extremes

    rng = np.random.default_rng(2)
    for d in (1, 2, 5, 31, 60):
        A = rng.standard_normal((d, d))
        H = A @ A.T * 1e-3 + np.diag(np.exp(rng.uniform(-12, 0, d)))
        ev = np.linalg.eigvalsh(H)
        lo, hi, s, t = _dense_extremes(H)
        assert abs(lo - ev[0]) <= 1e-13 * ev[-1] and abs(hi - ev[-1]) <= 1e-13 * ev[-1]
        assert np.linalg.norm(s) == pytest.approx(1.0) and np.linalg.norm(H @ s - lo * s) <= 1e-10 * ev[-1]
        assert np.linalg.norm(t) == pytest.approx(1.0) and np.linalg.norm(H @ t - hi * t) <= 1e-10 * ev[-1]


@given(seed=st.integers(0, 2**31 - 1), p=st.one_of(st.integers(1, 60), st.integers(445, 455)),
       steps=st.integers(1, 50), spread=st.sampled_from([1.0, 1e2, 1e5]), deferred=st.booleans())
def test_lanczos_extremes_lie_in_the_spectrum_and_are_exact_with_p_steps(seed, p, steps, spread, deferred):
    """:func:`gamma_extremes` (the diagnostics' λ(Γ)): Ritz values are inside [λ_min, λ_max] of the Γ the
    storage stands for (a deferred update included), exact to rounding once ``steps ≥ p``, and its vector
    comes back unit-norm for the next start — on both sides of :data:`SYMV_UPPER_FROM` (products from the
    whole of Γ, or from its upper triangle)."""
    from lbdnn.adaptation.least_squares import GAIN_STATE, gamma_extremes

    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((p, p)))
    lam = np.exp(rng.uniform(0.0, np.log(spread), p)) * 1e-3
    G = (Q * lam) @ Q.T
    G = 0.5 * (G + G.T)
    Wt = rng.standard_normal((2, p)) * 1e-2 * np.sqrt(lam.min())
    st_ = np.zeros(1, dtype=GAIN_STATE)
    st_[0]["deferred"], st_[0]["scale"] = int(deferred), 1.0 / 0.99        # Γ = σ·(G − W̃W̃ᵀ), σ = 1/0.99
    Gamma = ((G - Wt.T @ Wt) if deferred else G) / 0.99
    ev = np.linalg.eigvalsh(0.5 * (Gamma + Gamma.T))
    x, xt = rng.standard_normal(p), rng.standard_normal(p)
    lo, hi = gamma_extremes(G.copy(), Wt.copy(), st_.copy(), x, xt, steps, np.zeros((0, p)))
    tol = 1e-10 * ev[-1]
    assert ev[0] - tol <= lo <= hi <= ev[-1] + tol
    if steps >= p:
        assert abs(lo - ev[0]) <= 1e-8 * ev[-1] and abs(hi - ev[-1]) <= 1e-8 * ev[-1]
    assert np.linalg.norm(x) == pytest.approx(1.0, rel=1e-8)


@pytest.mark.parametrize("top", ["opposite", "nearly opposite", "zero", "nan", "same"])
def test_lanczos_start_from_both_vectors_survives_degenerate_top_vectors(top):
    """The Lanczos start ``x + xt``: with ``xt`` opposite ``x`` (the sum cancels: ``x`` alone), zero or NaN (a
    vector of ones instead) or equal to ``x``, the estimates still lie inside Γ's spectrum and both vectors
    come back unit-norm and finite."""
    from lbdnn.adaptation.least_squares import GAIN_STATE, gamma_extremes

    rng = np.random.default_rng(7)
    p = 30
    Q, _ = np.linalg.qr(rng.standard_normal((p, p)))
    lam = np.sort(np.exp(rng.uniform(-6.0, 0.7, p)))
    G = 0.5 * ((Q * lam) @ Q.T + ((Q * lam) @ Q.T).T)
    st_ = np.zeros(1, dtype=GAIN_STATE)
    st_[0]["scale"] = 1.0
    ev = np.linalg.eigvalsh(G)
    x = rng.standard_normal(p)
    xt = {"opposite": -x, "nearly opposite": -x * (1 + 1e-12), "zero": np.zeros(p), "nan": np.full(p, np.nan),
          "same": x.copy()}[top]
    lo, hi = gamma_extremes(G, np.zeros((2, p)), st_, x, xt, 10, np.zeros((0, p)))
    tol = 1e-10 * ev[-1]
    assert ev[0] - tol <= lo <= hi <= ev[-1] + tol
    for v in (x, xt):
        assert np.all(np.isfinite(v)) and np.linalg.norm(v) == pytest.approx(1.0, rel=1e-8)


@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 3), k=st.integers(2, 5))
def test_a_period_past_the_forgetting_bound_is_k_steps_of_a_kth_of_it(seed, n, k):
    """β0Δt > 1 (a late sample): the Γ step over Δt is ⌈β0Δt⌉ steps of Δt/⌈β0Δt⌉ with H held — Γ, Γ⁺Hᵀ and
    the certificates those of a gain stepped k times — and λ_max(Γ) stays below κ0."""
    rng = np.random.default_rng(seed)
    p, beta0, dt = 12, 10.0, 0.1 * k - 0.03               # β0Δt = k − 0.3: ⌈·⌉ = k
    one, twin = (LeastSquaresGain(p, 1.0, beta0=beta0, kappa0=2.0, lambda_min=1e-6, lambda_max=4.0)
                 for _ in range(2))
    for _ in range(4):
        H = rng.normal(size=(n, p))
        one.update(H, dt)
        for _ in range(k):
            twin.update(H, dt / k)
        np.testing.assert_allclose(one.Gamma, twin.Gamma, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(one.last_gain_Ht, twin.last_gain_Ht, rtol=1e-12, atol=1e-14)
        assert one.ub_max == twin.ub_max and one.updates == twin.updates
        assert np.linalg.eigvalsh(one.Gamma)[-1] <= one.ub_max * (1 + 1e-12) and one.ub_max <= 2.0   # κ0 at rounding


@pytest.mark.parametrize("call, field, message", [
    (lambda g: setattr(g, "Gamma", np.eye(3)), "Gamma", r"must have shape \(10, 10\), got \(3, 3\)"),
    (lambda g: setattr(g, "Gamma", np.full((10, 10), np.nan)), "Gamma", "must be finite"),
    (lambda g: g.update(np.ones((2, 5)), 0.01), "H", r"must have shape \(N, 10\), got \(2, 5\)"),
    (lambda g: g.update(np.ones((2, 60)), 0.01), "H", r"must have shape \(N, 10\), got \(2, 60\)"),
    (lambda g: g.update(np.ones(10), 0.01), "H", r"must have shape \(N, 10\), got \(10,\)"),
    (lambda g: g.update(np.full((2, 10), np.nan), 0.01), "H", "must be finite"),
    (lambda g: g.update(np.ones((2, 10)), float("nan")), "dt", "must be > 0 and finite, got nan"),
    (lambda g: g.update(np.ones((2, 10)), -1.0), "dt", "must be > 0 and finite, got -1.0"),
])
def test_the_gain_refuses_arrays_its_kernels_would_read_out_of_bounds(call, field, message):
    """The gain's kernels index Γ and H by p unchecked: a Γ of 3×3 set on a p = 10 gain, then an update,
    aborted the process (heap corruption); an H of 5 columns was read past its end; a NaN H or dt was
    "S is not positive definite"."""
    from lbdnn.adaptation.least_squares import EulerGain
    from lbdnn.errors import SettingsError

    for gain in (LeastSquaresGain(10, 1.0, 10.0, 2.0, 1e-5, 4.0), EulerGain(10, 1.0, 10.0, 2.0, 1e-5, 4.0)):
        with pytest.raises(SettingsError, match=rf"^{field}: {message}"):
            call(gain)
        assert gain.update(np.full((2, 10), 0.1), 0.01) is not None     # the gain is still whole


def test_the_laws_refuse_arrays_their_kernels_would_read_out_of_bounds():
    """CompositeAdaptation / TrackingAdaptation used directly: a regressor of another width, or r, E shorter than
    its rows, reached kernels that index by them unchecked (the gain's own checks came later)."""
    from lbdnn.adaptation import TrackingAdaptation
    from lbdnn.errors import SettingsError

    comp = CompositeAdaptation(np.zeros(10), LeastSquaresGain(10, 1.0, 10.0, 2.0, 1e-5, 4.0), 20.0, 1e-4,
                               BallProjection(100.0, 1.0))
    track = TrackingAdaptation(np.zeros(10), 1.0, 1e-4, BallProjection(100.0, 1.0))
    H, z = np.full((2, 10), 0.1), np.zeros(2)
    for call, field, message in (
            (lambda: comp.update(0.01, np.ones((2, 5)), z, z), "H", r"must have shape \(N, 10\), got \(2, 5\)"),
            (lambda: comp.update(0.01, H, np.zeros(3), z), "r", r"must have shape \(2,\), got \(3,\)"),
            (lambda: comp.update(0.01, H, z, np.zeros(1)), "E", r"must have shape \(2,\), got \(1,\)"),
            (lambda: comp.update(0.0, H, z, z), "dt", "must be > 0"),
            (lambda: track.update(0.01, np.ones((2, 50)), z), "H", r"must have shape \(N, 10\), got \(2, 50\)"),
            (lambda: track.update(0.01, H, np.array([np.nan, 0.0])), "r", "must be finite")):
        with pytest.raises(SettingsError, match=rf"^{field}: {message}"):
            call()
    comp.update(0.01, H, z, z)
    track.update(0.01, H, z)
