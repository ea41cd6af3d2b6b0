"""The 6-DOF UUV plant (SPEC §6): kinematics, earth-fixed vs body-frame dynamics, CasADi parity."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from lbdnn.plants import UUV, UUVParams
from lbdnn.plants.ops import casadi_ops
from lbdnn.references import HelixReference

PLANT = UUV()

_f = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
vec6 = arrays(np.float64, 6, elements=_f)
# Keep pitch away from the J2 singularity at ±π/2.
eta_s = arrays(np.float64, 6, elements=_f).map(lambda e: np.concatenate([e[:4], [e[4] * 0.4], e[5:]]))


def test_params_and_shapes():
    p = UUVParams()
    assert p.m == (215.0, 265.0, 265.0, 40.0, 80.0, 80.0)
    assert p.d1 == (70.0, 100.0, 200.0, 30.0, 50.0, 50.0)
    assert p.d2 == (100.0, 200.0, 50.0, 50.0, 100.0, 100.0)
    assert PLANT.n == PLANT.m == 6 and PLANT.name == "uuv"
    x, xd = np.array([0.1, -0.2, 0.3, 0.2, -0.4, 1.0]), np.array([0.5, -0.1, 0.2, 0.3, -0.2, 0.1])
    f, g = PLANT.fg(x, xd)
    assert f.shape == (6,) and g.shape == (6, 6)
    assert PLANT.f(x, xd).shape == (6,) and PLANT.g(x, xd).shape == (6, 6)
    assert PLANT.accel(x, xd, np.ones(6)).shape == (6,)
    assert PLANT.J(x).shape == (6, 6) and PLANT.Jdot(x, xd).shape == (6, 6)
    assert PLANT.body_velocity(x, xd).shape == (6,)
    assert PLANT.body_forces(x, np.ones(6)).shape == (6,)
    assert PLANT.body_dynamics(xd, np.ones(6)).shape == (6,)
    d = PLANT.to_dict()
    assert d["name"] == "uuv" and d["m"] == list(p.m) and d["d2"] == list(p.d2)
    with pytest.raises(ValueError):
        UUVParams(m=(1.0, 2.0))


def test_identity_at_zero_attitude():
    J = PLANT.J(np.zeros(6))
    np.testing.assert_allclose(J, np.eye(6), atol=1e-15)
    f, g = PLANT.fg(np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(f, 0.0, atol=1e-15)
    np.testing.assert_allclose(g, np.diag(1.0 / np.array(UUVParams().m)), rtol=1e-14)


@settings(max_examples=60, deadline=None)
@given(eta_s)
def test_J_structure(eta):
    J = PLANT.J(eta)
    J1 = J[:3, :3]
    np.testing.assert_allclose(J1.T @ J1, np.eye(3), atol=1e-12)
    assert np.linalg.det(J1) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(J[:3, 3:], 0.0)
    np.testing.assert_allclose(J[3:, :3], 0.0)
    np.testing.assert_allclose(PLANT.J_inv(eta) @ J, np.eye(6), atol=1e-10)
    # ZYX convention: J1 = Rz(ψ) Ry(θ) Rx(φ)
    phi, th, psi = eta[3:]
    Rx = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
    Ry = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    Rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    np.testing.assert_allclose(J1, Rz @ Ry @ Rx, atol=1e-13)


@settings(max_examples=60, deadline=None)
@given(eta_s, vec6)
def test_Jdot_matches_finite_differences(eta0, etadot):
    h = 1e-6
    fd = (PLANT.J(eta0 + h * etadot) - PLANT.J(eta0 - h * etadot)) / (2 * h)
    scale = 1.0 + np.abs(fd).max()
    np.testing.assert_allclose(PLANT.Jdot(eta0, etadot), fd, atol=1e-6 * scale)


@settings(max_examples=60, deadline=None)
@given(vec6)
def test_coriolis_skew_symmetric_and_paper_pattern(nu):
    C = PLANT.coriolis(nu)
    np.testing.assert_allclose(C, -C.T, atol=0)
    m = np.array(UUVParams().m)
    np.testing.assert_allclose(C[2], [0, 0, 0, m[1] * nu[1], -m[0] * nu[0], 0])
    np.testing.assert_allclose(C[0], [0, 0, 0, 0, m[2] * nu[2], -m[1] * nu[1]])
    assert abs(nu @ C @ nu) <= 1e-9 * (1 + np.abs(C).max() * (nu @ nu))


@settings(max_examples=60, deadline=None)
@given(vec6, vec6)
def test_body_dynamics_matches_matrices(nu, tau_b):
    M, C, D = PLANT.mass_matrix(), PLANT.coriolis(nu), PLANT.damping(nu)
    expected = np.linalg.solve(M, tau_b - C @ nu - D @ nu)
    np.testing.assert_allclose(PLANT.body_dynamics(nu, tau_b), expected, rtol=1e-12, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(eta_s, vec6, arrays(np.float64, 6, elements=st.floats(-300, 300)))
def test_earth_fixed_matches_body_frame(eta, etadot, tau_n):
    """η̈ = f + g τ_n equals J ν̇ + J̇ ν with ν̇ from the body equations and τ_b = Jᵀ τ_n."""
    f, g = PLANT.fg(eta, etadot)
    J, Jd = PLANT.J(eta), PLANT.Jdot(eta, etadot)
    nu = PLANT.body_velocity(eta, etadot)
    np.testing.assert_allclose(J @ nu, etadot, atol=1e-12 * (1 + np.abs(etadot).max()) * 1e2)
    tau_b = PLANT.body_forces(eta, tau_n)
    np.testing.assert_allclose(tau_b, J.T @ tau_n)
    np.testing.assert_allclose(PLANT.earth_forces(eta, tau_b), tau_n, rtol=1e-9, atol=1e-9)
    eta_dd = J @ PLANT.body_dynamics(nu, tau_b) + Jd @ nu
    lhs = f + g @ tau_n
    np.testing.assert_allclose(lhs, eta_dd, rtol=1e-9, atol=1e-9 * (1 + np.abs(eta_dd).max()))


@settings(max_examples=60, deadline=None)
@given(eta_s, vec6)
def test_paper_matrix_form(eta, etadot):
    """f, g agree with the paper's M̄, C̄, D̄ written literally with explicit inverses."""
    J, Jd = PLANT.J(eta), PLANT.Jdot(eta, etadot)
    Ji = np.linalg.inv(J)
    nu = Ji @ etadot
    M, C, D = PLANT.mass_matrix(), PLANT.coriolis(nu), PLANT.damping(nu)
    Mb = Ji.T @ M @ Ji
    Cb = Ji.T @ (C - M @ Ji @ Jd) @ Ji
    Db = Ji.T @ D @ Ji
    f_ref = -np.linalg.solve(Mb, Cb @ etadot + Db @ etadot)
    g_ref = np.linalg.inv(Mb)
    f, g = PLANT.fg(eta, etadot)
    np.testing.assert_allclose(g, g_ref, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(f, f_ref, rtol=1e-7, atol=1e-8 * (1 + np.abs(f_ref).max()))
    np.testing.assert_allclose(g, g.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(g) > 0)


def _rk4(fun, y, dt, steps):
    for _ in range(steps):
        k1 = fun(y)
        k2 = fun(y + 0.5 * dt * k1)
        k3 = fun(y + 0.5 * dt * k2)
        k4 = fun(y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


@pytest.mark.parametrize("seed", [0, 1])
def test_energy_conserved_without_damping(seed):
    plant = UUV(UUVParams(d1=(0.0,) * 6, d2=(0.0,) * 6))
    rng = np.random.default_rng(seed)
    eta0 = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 3)])
    nu0 = rng.uniform(-0.3, 0.3, 6)
    etadot0 = plant.J(eta0) @ nu0
    M = np.array(plant.params.m)

    def energy(y):
        nu = plant.body_velocity(y[:6], y[6:])
        return 0.5 * nu @ (M * nu)

    def rhs(y):
        f, _ = plant.fg(y[:6], y[6:])
        return np.concatenate([y[6:], f])

    y0 = np.concatenate([eta0, etadot0])
    y = _rk4(rhs, y0, 1e-3, 3000)  # 3 s, no input
    assert abs(y[4]) < 1.2
    e0, e1 = energy(y0), energy(y)
    assert abs(e1 - e0) / e0 < 1e-6
    # And the motion is not trivial.
    assert np.linalg.norm(y[:6] - eta0) > 0.1


def test_damping_dissipates():
    rng = np.random.default_rng(3)
    eta = np.array([0.0, 0.0, 0.0, 0.2, -0.3, 0.4])
    for _ in range(20):
        etadot = rng.uniform(-1, 1, 6)
        f, _ = PLANT.fg(eta, etadot)
        nu = PLANT.body_velocity(eta, etadot)
        # d/dt ½νᵀMν = νᵀMν̇ = −νᵀDν < 0 with τ = 0
        nudot = PLANT.body_dynamics(nu, np.zeros(6))
        J, Jd = PLANT.J(eta), PLANT.Jdot(eta, etadot)
        np.testing.assert_allclose(J @ nudot + Jd @ nu, f, rtol=1e-10, atol=1e-12)
        assert nu @ (np.array(PLANT.params.m) * nudot) < 0


def test_casadi_matches_numpy():
    import casadi as ca   # a dependency: never skipped
    ops = casadi_ops()
    rng = np.random.default_rng(7)
    for sym in (ca.SX, ca.MX):
        x, xd = sym.sym("x", 6), sym.sym("xd", 6)
        f, g = PLANT.dynamics(x, xd, ops)
        assert f.shape == (6, 1) and g.shape == (6, 6)
        fun = ca.Function("fg", [x, xd], [f, g])
        Jfun = ca.Function("J", [x, xd], [PLANT.J(x, ops), PLANT.Jdot(x, xd, ops)])
        for _ in range(10):
            eta = rng.uniform(-2, 2, 6)
            eta[4] = rng.uniform(-1.2, 1.2)
            etadot = rng.uniform(-2, 2, 6)
            fs, gs = fun(eta, etadot)
            fn, gn = PLANT.fg(eta, etadot)
            np.testing.assert_allclose(np.array(fs).ravel(), fn, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(np.array(gs), gn, rtol=1e-12, atol=1e-15)
            Js, Jds = Jfun(eta, etadot)
            np.testing.assert_allclose(np.array(Js), PLANT.J(eta), atol=1e-14)
            np.testing.assert_allclose(np.array(Jds), PLANT.Jdot(eta, etadot), atol=1e-12)


@pytest.mark.parametrize("z_rate", [0.1, 0.25])
def test_helix_reference(z_rate):
    ref = HelixReference(z_rate=z_rate) if z_rate != 0.1 else HelixReference()
    assert ref.n == 6
    x0, v0, a0 = ref(0.0)
    np.testing.assert_allclose(x0, [2, 0, 0, 0, 0, 0])
    h = 1e-5
    for t in np.linspace(0, 30, 13):
        x, v, a = ref(t)
        assert x.shape == v.shape == a.shape == (6,)
        np.testing.assert_allclose(x, [2 * np.cos(0.5 * t), 2 * np.sin(0.5 * t), z_rate * t, 0, 0, -0.125 * t])
        xp, vp, _ = ref(t + h)
        xm, vm, _ = ref(t - h)
        np.testing.assert_allclose(v, (xp - xm) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(a, (vp - vm) / (2 * h), atol=1e-8)
    X, V, A = ref.sample(np.linspace(0, 1, 5))
    assert X.shape == V.shape == A.shape == (5, 6)
