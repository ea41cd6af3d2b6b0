"""The NMPC baseline (SPEC §4, §5, §7): bounds, convergence, failure fallback, model identity."""
from __future__ import annotations

import logging
import os
import shutil
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lbdnn.controllers.base import Controller
from lbdnn.controllers.nmpc import NMPC, NMPCSettings
from lbdnn.errors import SettingsError
from lbdnn.plants import TwoLink
from lbdnn.references import TwoLinkReference
from lbdnn.simulator import _rk4

PLANT = TwoLink()
REF = TwoLinkReference()
DT = 0.01

_CACHE: dict = {}


def shared(**kw) -> NMPC:
    """One controller per settings (building is cheap, but not free); reset before each use."""
    key = tuple(sorted(kw.items()))
    if key not in _CACHE:
        _CACHE[key] = NMPC(PLANT, REF, NMPCSettings(**kw))
    c = _CACHE[key]
    c.reset()
    return c


def simulate(ctrl, x0, duration, substeps=4):
    x, v = np.array(x0, dtype=float), np.zeros(2)
    T, E, U = [], [], []
    for k in range(int(round(duration / DT))):
        t = k * DT
        u = ctrl.step(t, np.concatenate([x, v]))
        T.append(t)
        E.append(x - REF(t)[0])
        U.append(u)
        X = _rk4(PLANT, np.concatenate([x, v]), u, DT / substeps, substeps)   # the simulator's integrator
        x, v = X[:2], X[2:]
    return np.array(T), np.array(E), np.array(U)


# ---------------------------------------------------------------- interface
def test_interface_and_defaults():
    c = shared()
    assert isinstance(c, Controller)
    assert c.method == "mpc" and c.has_model is False
    s = NMPCSettings()
    assert (s.horizon, s.dt_model, s.q_e, s.q_r, s.r_u, s.u_max) == (5, 0.01, 1.0, 1.0, 1e-4, 50.0)
    assert c.model_estimate(np.zeros(4)) is None


# ---------------------------------------------------------------- bounds
finite = dict(allow_nan=False, allow_infinity=False)
near = st.floats(-2.0, 2.0, **finite)
far = st.floats(-1e3, 1e3, **finite)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(x=st.lists(st.one_of(near, far), min_size=4, max_size=4), t=st.floats(0.0, 100.0, **finite),
       which=st.sampled_from(["sqp", "ipopt", "tuple"]))
def test_bounds_never_violated(x, t, which):
    if which == "tuple":
        c, umax = shared(u_max=(30.0, 7.5)), np.array([30.0, 7.5])
    else:
        c, umax = shared(solver=which), np.full(2, 50.0)
    for k in range(3):  # a few consecutive (warm-started) solves
        u = c.step(t + k * DT, np.array(x))
        assert u.shape == (2,)
        assert np.all(np.isfinite(u))
        assert np.all(np.abs(u) <= umax), u


@pytest.mark.parametrize("solver", ["sqp", "ipopt"])
def test_bound_active_far_from_reference(solver):
    c = shared(solver=solver)
    u = c.step(0.0, np.array([3.0, -3.0, 0.0, 0.0]))
    # Far away, the optimum pushes against the box (SPEC §5: |u_i| ≤ 50 N·m); the interior-point
    # method stops just inside it.
    np.testing.assert_allclose(np.abs(u), 50.0, rtol=0, atol=1e-6 if solver == "sqp" else 1e-3)
    assert np.all(np.abs(u) <= 50.0)
    assert c.solver_failures == 0


@pytest.mark.parametrize("solver", ["sqp", "ipopt"])
def test_no_failures_from_large_errors(solver):
    # The objective scaling keeps the solvers converging far from the reference (J ~ 1e5).
    c = NMPC(PLANT, REF, NMPCSettings(solver=solver))
    rng = np.random.default_rng(3)
    for _ in range(40):
        c.reset()
        c.step(0.0, rng.uniform(-30, 30, 4))
        assert c.solver_failures == 0, c.last_status


# ---------------------------------------------------------------- model and NLP
def test_symbolic_model_equals_plant():
    c = shared()
    rng = np.random.default_rng(0)
    for _ in range(50):
        x = rng.uniform(-np.pi, np.pi, 2)
        xd = rng.uniform(-5, 5, 2)
        f, g = c.model_fg(x, xd)
        np.testing.assert_allclose(np.asarray(f).ravel(), PLANT.f(x, xd), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(g), PLANT.g(x, xd), rtol=1e-12, atol=1e-12)


def euler_cost(c, t, x, v, U, alpha1=5.0):
    """The documented objective, rebuilt with the numeric plant."""
    s = c.settings
    J = 0.0
    for i in range(s.horizon):
        f, g = PLANT.fg(x, v)
        x, v = x + s.dt_model * v, v + s.dt_model * (f + g @ U[i])
        xr, vr, _ = REF(t + (i + 1) * s.dt_model)
        e = x - xr
        r = (v - vr) + alpha1 * e
        J += s.q_e * e @ e + s.q_r * r @ r + s.r_u * U[i] @ U[i]
    return J


def test_nlp_objective_matches_documented_indexing():
    c = shared(q_e=2.0, q_r=0.5, r_u=1e-3)
    rng = np.random.default_rng(1)
    for _ in range(10):
        t = rng.uniform(0, 20)
        x, v = rng.uniform(-1, 1, 2), rng.uniform(-2, 2, 2)
        U = rng.uniform(-50, 50, (5, 2))
        assert c.predicted_cost(t, x, v, U) == pytest.approx(euler_cost(c, t, x, v, U), rel=1e-12)


def test_solution_is_a_local_optimum_and_warm_start_does_not_change_it():
    x0 = np.array([0.3, -0.2, 0.5, 0.1])
    warm = shared()
    for k in range(20):  # build up a warm start on a nearby trajectory
        warm.step(k * DT, x0 * (1 - 0.01 * k))
    t = 20 * DT
    u_warm = warm.step(t, x0)
    cold = NMPC(PLANT, REF, NMPCSettings())
    u_cold = cold.step(t, x0)
    np.testing.assert_allclose(u_warm, u_cold, atol=1e-5)
    # IPOPT finds the same optimum.
    u_ip = NMPC(PLANT, REF, NMPCSettings(solver="ipopt")).step(t, x0)
    np.testing.assert_allclose(u_ip, u_cold, atol=1e-3)
    # Perturbing the optimal plan does not lower the cost (first input at the optimum).
    U = cold._w0  # the shifted plan; re-solve to get the full plan
    sol = cold._solver(x0=U, p=cold._params(t, x0[:2], x0[2:]), lbx=cold._lbx, ubx=cold._ubx)
    Uopt = np.asarray(sol["x"]).reshape(5, 2)
    J0 = euler_cost(cold, t, x0[:2], x0[2:], Uopt)
    rng = np.random.default_rng(2)
    for _ in range(20):
        Up = np.clip(Uopt + rng.normal(0, 0.1, Uopt.shape), -50, 50)
        assert euler_cost(cold, t, x0[:2], x0[2:], Up) >= J0 - 1e-12


@pytest.mark.parametrize("solver,warm_dual", [("sqp", False), ("sqp", True), ("ipopt", False), ("ipopt", True)])
def test_buffered_solve_is_the_dict_call(solver, warm_dual):
    """:meth:`NMPC._nlp_solve` (numpy buffers) gives CasADi's own dict call's numbers, bit for bit, along a
    warm-started sequence: every input in its place, λ_x(0) zero without a dual warm start."""
    c = NMPC(PLANT, REF, NMPCSettings(solver=solver, warm_start_dual=warm_dual))
    x0 = np.array([0.3, -0.2, 0.5, 0.1])
    for k in range(4):
        c.step(k * DT, x0 * (1 - 0.05 * k))            # a warm start and duals that are not zero
        p = c._params(k * DT, x0[:2], x0[2:])
        args = {"x0": c._w0, "p": p, "lbx": c._lbx, "ubx": c._ubx}
        if warm_dual:
            args["lam_x0"] = c._lam0
            assert np.any(c._lam0 != 0) or k == 0
        sol = c._solver(**args)
        status = c._solver.stats()["return_status"]
        w, lam, stats = c._nlp_solve(p)
        np.testing.assert_array_equal(w, np.asarray(sol["x"]).ravel())
        np.testing.assert_array_equal(lam, np.asarray(sol["lam_x"]).ravel())
        assert stats["return_status"] == status


# ---------------------------------------------------------------- closed loop
def test_closed_loop_converges_on_nominal_two_link():
    c = NMPC(PLANT, REF, NMPCSettings())
    T, E, U = simulate(c, [1.0, -1.0], duration=5.0)
    enorm = np.linalg.norm(E, axis=1)
    assert enorm[0] > 1.0
    tail = T >= 3.0
    assert np.degrees(np.sqrt(np.mean(enorm[tail] ** 2))) < 0.5
    assert np.degrees(enorm[-1]) < 0.5
    assert np.all(np.abs(U) <= 50.0)
    st_ = c.solve_stats()
    assert st_["solver_failures"] == 0 and st_["solves"] == 500
    assert set(st_) == {"solve_ms_median", "solve_ms_p95", "solver_failures", "solves"}


def test_open_loop_predicts_from_reference_state():
    t = 1.23
    xr, vr, _ = REF(t)
    a = NMPC(PLANT, REF, NMPCSettings())
    b = NMPC(PLANT, REF, NMPCSettings())
    u_lost = a.step(t, None)
    u_ref = b.step(t, np.concatenate([xr, vr]))
    np.testing.assert_allclose(u_lost, u_ref, atol=1e-9)
    assert len(a.solve_times) == 1
    # Resumes with feedback afterwards.
    u = a.step(t + DT, np.array([0.5, 0.5, 0.0, 0.0]))
    assert np.all(np.isfinite(u)) and a.solver_failures == 0


def test_reset_clears_state():
    c = NMPC(PLANT, REF, NMPCSettings())
    u1 = c.step(0.0, np.array([1.0, -1.0, 0.0, 0.0]))
    c.step(DT, np.array([0.9, -0.9, 0.0, 0.0]))
    c.reset()
    assert c.solve_times == [] and c.solver_failures == 0
    np.testing.assert_allclose(c.step(0.0, np.array([1.0, -1.0, 0.0, 0.0])), u1, atol=1e-9)


# ---------------------------------------------------------------- failure fallback
def test_max_iter_reached_fails_and_applies_previous_input(caplog):
    c = NMPC(PLANT, REF, NMPCSettings(max_iter=1))
    with caplog.at_level(logging.WARNING, logger="lbdnn.nmpc"):
        u0 = c.step(0.0, np.array([1.0, -1.0, 0.0, 0.0]))
        u1 = c.step(DT, np.array([1.0, -1.0, 0.0, 0.0]))
    np.testing.assert_array_equal(u0, np.zeros(2))  # no previous input: zero
    np.testing.assert_array_equal(u1, np.zeros(2))
    assert c.solver_failures == 2
    assert c.solve_stats()["solver_failures"] == 2
    msgs = [r.getMessage() for r in caplog.records if r.name == "lbdnn.nmpc"]
    assert len(msgs) == 2
    assert "t = 0 " in msgs[0] and "t = 0.01 " in msgs[1]
    assert "Maximum_Iterations_Exceeded" in msgs[0]


def test_an_nlp_that_fails_from_the_start_stops_the_run():
    """mpc.dt_model = 1e300 failed every solve, and the run reported the zero input's results as the MPC's
    (exit 0); the fifth failure in a row from the start now stops it, naming the status."""
    from lbdnn.controllers.nmpc import FAILED_FROM_THE_START
    from lbdnn.errors import ControllerError

    c = NMPC(PLANT, REF, NMPCSettings(max_iter=1))
    y = np.array([1.0, -1.0, 0.0, 0.0])
    for k in range(FAILED_FROM_THE_START - 1):
        c.step(k * DT, y)
    with pytest.raises(ControllerError, match=r"first 5 solves all failed \(last status: Maximum_Iterations_Exceeded"):
        c.step((FAILED_FROM_THE_START - 1) * DT, y)


def test_jit_flags_are_words_each_quoted_for_the_shell():
    """A flag reached CasADi's shell compiler as shell syntax (`-O1 ; touch x ;` ran `touch`); each is now one
    quoted word, so any word is accepted (`-isystem`, a path) and an empty one refused."""
    assert NMPCSettings(jit_flags=("-isystem", "/usr/include", "-Wl,-rpath,/a:/b")).jit_flags[0] == "-isystem"
    with pytest.raises(SettingsError, match=r"^jit_flags\[1\]: must be one non-empty compiler argument"):
        NMPCSettings(jit_flags=("-O1", ""))


def test_an_nlp_that_fails_at_first_and_then_solves_goes_on():
    """Four failed cold-start solves and then a good one: the run continues (only five failures from the start
    stop it), and later failures never do."""
    from lbdnn.controllers.nmpc import FAILED_FROM_THE_START

    c = NMPC(PLANT, REF, NMPCSettings())
    y = np.array([0.5, -0.5, 0.0, 0.0])
    c._nlp_solve = _fake_solve(c, "fail")
    for k in range(FAILED_FROM_THE_START - 1):
        c.step(k * DT, y)
    del c._nlp_solve
    u = c.step((FAILED_FROM_THE_START - 1) * DT, y)
    assert np.any(u != 0) and c.solver_failures == FAILED_FROM_THE_START - 1
    c._nlp_solve = _fake_solve(c, "fail")
    for k in range(FAILED_FROM_THE_START, 3 * FAILED_FROM_THE_START):
        np.testing.assert_array_equal(c.step(k * DT, y), u)
    assert c.solver_failures == (FAILED_FROM_THE_START - 1) + 2 * FAILED_FROM_THE_START


def _fake_solve(controller, mode):
    """Stands in for the NLP solve (:meth:`NMPC._nlp_solve`): fails in a chosen way."""

    def solve(p):
        if mode == "raise":
            raise RuntimeError("boom")
        w = np.full(controller._w0.shape, np.nan if mode == "nan" else 1e6)
        stats = ({"success": True, "return_status": "Solve_Succeeded"} if mode == "nan"
                 else {"success": False, "return_status": "Infeasible_Problem_Detected"})
        return w, np.zeros_like(w), stats

    return solve


@pytest.mark.parametrize("mode,status", [("nan", "non-finite"), ("fail", "Infeasible_Problem_Detected"),
                                         ("raise", "boom")])
def test_injected_failure_applies_previous_input(mode, status, caplog):
    c = NMPC(PLANT, REF, NMPCSettings())
    y = np.array([0.5, -0.5, 0.0, 0.0])
    u_prev = c.step(0.0, y)
    assert np.any(u_prev != 0)
    c._nlp_solve = _fake_solve(c, mode)
    with caplog.at_level(logging.WARNING, logger="lbdnn.nmpc"):
        u = c.step(DT, y)
        u2 = c.step(2 * DT, y)
    np.testing.assert_array_equal(u, u_prev)
    np.testing.assert_array_equal(u2, u_prev)
    assert c.solver_failures == 2
    assert len(c.solve_times) == 3
    rec = [r.getMessage() for r in caplog.records if r.name == "lbdnn.nmpc"]
    assert len(rec) == 2 and status in rec[0] and "t = 0.01" in rec[0]
    # The real solver recovers from whatever warm start is left.
    del c._nlp_solve
    u3 = c.step(3 * DT, y)
    assert np.all(np.isfinite(u3)) and np.all(np.abs(u3) <= 50.0)
    assert c.solver_failures == 2


# ---------------------------------------------------------------- settings
@pytest.mark.parametrize("field,value", [
    ("horizon", 0), ("horizon", 2.5), ("horizon", True), ("dt_model", 0.0), ("dt_model", float("nan")),
    ("q_e", -1.0), ("q_r", float("inf")), ("r_u", 0.0), ("u_max", -5.0), ("u_max", ()),
    ("u_max", (50.0, 0.0)), ("u_max", "50"), ("solver", "snopt"), ("qpsol", "gurobi"),
    ("hessian", "bfgs"), ("max_iter", -1), ("max_iter", 0), ("tol", 0.0), ("expand", "yes"), ("jit", 1),
    ("warm_start_dual", None), ("jit_flags", (1,)),
])
def test_settings_validation_names_field(field, value):
    with pytest.raises(SettingsError) as exc:
        NMPCSettings(**{field: value})
    assert exc.value.field == field
    assert str(exc.value).startswith(field + ":")


def test_u_max_length_must_match_inputs():
    with pytest.raises(SettingsError) as exc:
        NMPC(PLANT, REF, NMPCSettings(u_max=(1.0, 2.0, 3.0)))
    assert exc.value.field == "u_max"


def test_alpha1_validated():
    with pytest.raises(SettingsError) as exc:
        NMPC(PLANT, REF, NMPCSettings(), alpha1=-1.0)
    assert exc.value.field == "alpha1"


# ---------------------------------------------------------------- jit
def test_jit_fallback_when_compilation_fails(caplog, tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    cwd = os.getcwd()
    with caplog.at_level(logging.WARNING, logger="lbdnn.nmpc"):
        c = NMPC(PLANT, REF, NMPCSettings(jit=True, jit_flags=("--no-such-gcc-flag",)))
    assert not c.jit_active
    assert any("jit compilation failed" in r.getMessage() for r in caplog.records)
    assert os.getcwd() == cwd and list(tmp_path.iterdir()) == []
    u = c.step(0.0, np.array([0.1, 0.1, 0.0, 0.0]))
    np.testing.assert_allclose(u, shared().step(0.0, np.array([0.1, 0.1, 0.0, 0.0])), atol=1e-9)


def test_jit_same_result_and_leaves_nothing_behind(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    before = set(os.listdir(os.getcwd()))
    c = NMPC(PLANT, REF, NMPCSettings(jit=True))
    # with a C compiler on PATH the JIT must work (no skip that would hide its failure); without one the
    # controller falls back to the interpreted solver, which the rest of the test checks the same way
    assert c.jit_active == bool(shutil.which("cc") or shutil.which("gcc"))
    assert list(tmp_path.iterdir()) == [] and set(os.listdir(os.getcwd())) == before
    y = np.array([0.4, -0.3, 0.2, 0.0])
    np.testing.assert_allclose(c.step(0.0, y), shared().step(0.0, y), atol=1e-9)
