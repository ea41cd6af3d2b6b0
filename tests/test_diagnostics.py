"""Excitation and identification diagnostics (issue 8): the windowed ∫Φ'ᵀΦ' monitor and the PE verdict."""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbdnn.adaptation import LeastSquaresGain
from lbdnn.adaptation.diagnostics import EXCITATION_KEYS, ExcitationMonitor, excitation_summary
from lbdnn.experiments import preset
from lbdnn.experiments import common, registry, two_link
from lbdnn.references import ConstantReference
from lbdnn.simulator import simulate


def _two_link(duration):
    cfg = preset("two-link")
    return dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, duration=duration))


def _run(cfg, reference, method="composite", **kw):
    plant = registry.build_plant(cfg)
    net = common.build_network(cfg)
    theta0 = common.initial_weights(cfg, net)
    ctrl = common.build_controller(cfg, method, plant, reference, network=net, theta0=theta0)
    for k, v in kw.items():
        setattr(ctrl, k, v)
    res = simulate(plant, ctrl, reference, cfg.x0, cfg.xd0, common.sim_options(cfg, reference),
                   noise=common.noise_for(cfg, reference))
    return res, ctrl


def test_exciting_reference_and_set_point_are_told_apart():
    cfg = _two_link(12.0)
    res_pe, ctrl_pe = _run(cfg, registry.build_reference(cfg))
    res_sp, ctrl_sp = _run(cfg, ConstantReference([0.2, -0.3]))
    met_pe = two_link.metrics(res_pe, cfg, ctrl_pe)
    met_sp = two_link.metrics(res_sp, cfg, ctrl_sp)
    assert met_pe["persistently_exciting"] is True
    assert met_sp["persistently_exciting"] is False
    ex_pe, ex_sp = met_pe["excitation"], met_sp["excitation"]
    assert ex_pe["windows"] == ex_sp["windows"] == 11 and ex_pe["windows_used"] == 5
    # The set-point excites only the n = 2 directions a constant regressor can; the helix-like reference more.
    assert ex_sp["rank_median"] <= 3 < 2 * cfg.n < ex_pe["rank_min"]
    # Neither is PE in all p = 157 directions (p ≫ n): reported, honestly, as not full rank.
    assert ex_pe["full_rank"] is False and ex_sp["full_rank"] is False
    assert 0 < ex_pe["lambda_min_gamma_final"] < ex_pe["lambda_max_gamma_final"] <= cfg.gains.gamma_max_value
    # Methods without a network carry no verdict.
    short = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, duration=1.0))
    res_pd, ctrl_pd = _run(short, registry.build_reference(cfg), method="pd")
    assert "persistently_exciting" not in two_link.metrics(res_pd, short, ctrl_pd)


def _exact_gamma_spectra_at_close(ctrl) -> list:
    """Γ's exact spectrum at each window close of ``ctrl``'s monitor, appended to the returned list."""
    at_close, close = [], ctrl.excitation._close

    def spy_close():
        at_close.append(np.linalg.eigvalsh(ctrl.adaptation.gain.Gamma))
        close()

    ctrl.excitation._close = spy_close
    return at_close


def test_windowed_values_match_brute_force_and_change_nothing():
    cfg = _two_link(3.0)
    ref = registry.build_reference(cfg)
    plant, net = registry.build_plant(cfg), common.build_network(cfg)
    theta0 = common.initial_weights(cfg, net)
    ctrl = common.build_controller(cfg, "composite", plant, ref, network=net, theta0=theta0)
    ctrl.excitation = ExcitationMonitor(net.num_params, window=0.5, rel_threshold=1e-6,
                                        gain=ctrl.adaptation.gain, gamma_exact=True)
    seen = []
    update = ctrl.adaptation.update

    def spy(dt, H, r, E):
        seen.append((dt, H.copy()))
        return update(dt, H, r, E)

    ctrl.adaptation.update = spy
    at_close = _exact_gamma_spectra_at_close(ctrl)
    res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, common.sim_options(cfg, ref), noise=common.noise_for(cfg, ref))
    d = res.diagnostics
    for k in EXCITATION_KEYS + ("lambda_min_gamma", "lambda_max_gamma", "beta", "theta_norm"):
        assert d[k].shape == res.t.shape
    # 300 advances for 300 samples (the last one at t = T, after the last logged sample): windows of 50
    # close after advances 50, 100, …, 300; the sixth closes at T and is in no logged sample.
    per = 50
    ends = np.flatnonzero(np.diff(np.concatenate(([0.0], d["excitation_windows"]))) > 0)
    assert len(ends) == 5 and len(at_close) == 6 and len(seen) == 300
    assert np.all(np.isnan(d["excitation_min"][: ends[0]]))
    for w, k in enumerate(ends):
        block = seen[w * per:(w + 1) * per]
        W = sum(dt * H.T @ H for dt, H in block)
        ev = np.linalg.eigvalsh(W)
        scale = ev[-1]
        assert d["excitation_max"][k] == pytest.approx(scale, rel=1e-10)
        assert abs(d["excitation_min"][k] - ev[0]) <= 1e-10 * scale
        rank_bf = np.count_nonzero(ev > 1e-6 * scale)
        assert abs(d["excitation_rank"][k] - rank_bf) <= 1           # a borderline eigenvalue may flip by rounding
        nxt = ends[w + 1] if w + 1 < len(ends) else len(res.t)
        assert np.all(d["excitation_max"][k:nxt] == d["excitation_max"][k])   # held between windows
        assert d["lambda_min_gamma"][k] == pytest.approx(at_close[w][0], rel=1e-8)
        assert d["lambda_max_gamma"][k] == pytest.approx(at_close[w][-1], rel=1e-10)
    # the last closed window's spectrum, exactly
    W = sum(dt * H.T @ H for dt, H in seen[5 * per:6 * per])
    np.testing.assert_allclose(ctrl.excitation.last_spectrum, np.linalg.eigvalsh(W), atol=1e-10 * scale)
    # observing changes nothing: the same run without the monitor is identical bit for bit
    ctrl2 = common.build_controller(cfg, "composite", plant, ref, network=net, theta0=theta0)
    ctrl2.excitation = None
    res2 = simulate(plant, ctrl2, ref, cfg.x0, cfg.xd0, common.sim_options(cfg, ref), noise=common.noise_for(cfg, ref))
    assert np.array_equal(res.u, res2.u) and np.array_equal(res.theta, res2.theta)
    assert "excitation_rank" not in res2.diagnostics


def test_lanczos_estimates_of_gamma_bracket_the_exact_extremes():
    """The default λ(Γ) of each window are Ritz values: inside Γ's spectrum, and close to its ends once the
    warm start has followed Γ for a few windows (a cold start resolves λ_min(Γ) ≈ 0 slowly)."""
    cfg = _two_link(12.0)
    ref = registry.build_reference(cfg)
    plant, net = registry.build_plant(cfg), common.build_network(cfg)
    ctrl = common.build_controller(cfg, "composite", plant, ref, network=net, theta0=common.initial_weights(cfg, net))
    assert ctrl.excitation.gamma_exact is False
    at_close = _exact_gamma_spectra_at_close(ctrl)
    res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, common.sim_options(cfg, ref), noise=common.noise_for(cfg, ref))
    d = res.diagnostics
    ends = np.flatnonzero(np.diff(np.concatenate(([0.0], d["excitation_windows"]))) > 0)
    assert len(ends) == 11
    rel_min = []
    for w, k in enumerate(ends):
        lo, hi = at_close[w][0], at_close[w][-1]
        est_lo, est_hi = d["lambda_min_gamma"][k], d["lambda_max_gamma"][k]
        assert lo * (1 - 1e-9) <= est_lo and est_hi <= hi * (1 + 1e-9)     # Ritz values lie in the spectrum
        assert d["lambda_min_gamma_lb"][k] <= lo                           # the certificate, from below
        assert est_hi >= hi * (1 - 1e-3)
        rel_min.append(est_lo / lo - 1)
    assert max(rel_min) < 2e-2, rel_min


def test_monitor_gram_route_and_growth():
    rng = np.random.default_rng(3)
    p = 40
    mon = ExcitationMonitor(p, window=1.0)
    Hs = [rng.standard_normal((2, p)) for _ in range(7)]
    for H in Hs[:6]:
        assert not mon.add(H, 0.1)                                    # 12 rows < p: the Gram route
    W = sum(0.1 * H.T @ H for H in Hs[:6])
    np.testing.assert_allclose(mon.window_matrix(), W, atol=1e-12)
    np.testing.assert_allclose(mon.window_spectrum(), np.linalg.eigvalsh(W), atol=1e-10)
    mon2 = ExcitationMonitor(p, window=10.0)
    for _ in range(60):                                                # far beyond the first buffer guess
        mon2.add(rng.standard_normal((2, p)), 0.05)
    assert mon2.window_matrix().shape == (p, p) and mon2._rows == 120
    with pytest.raises(ValueError, match="window"):
        ExcitationMonitor(p, window=0.0)


def test_summary_needs_a_monitor_and_figure_is_drawn(tmp_path):
    cfg = _two_link(2.5)
    res, ctrl = _run(cfg, registry.build_reference(cfg))
    s = excitation_summary(res, ctrl, n=2)
    assert s["excitation"]["windows"] == 2 and s["persistently_exciting"] in (True, False)

    class NoMonitor:
        excitation = None

    assert excitation_summary(res, NoMonitor()) == {}
    from lbdnn.plotting import diagnostics_figure

    paths = diagnostics_figure({"composite": res, "pd": None}, tmp_path, title="t", rank_required=4)
    assert (tmp_path / "diagnostics.png").read_bytes()[:4] == b"\x89PNG" and len(paths) == 2
    assert diagnostics_figure({"pd": None}, tmp_path) == []


def test_composite_without_exact_gamma_spectrum_keeps_the_window_and_the_certificates():
    """``excitation_gamma=False``: no per-window eigvalsh of Γ, same windowed excitation, same trajectory."""
    from lbdnn.controllers.feedback import composite_controller

    cfg = _two_link(2.0)
    ref = registry.build_reference(cfg)
    plant, net = registry.build_plant(cfg), common.build_network(cfg)
    theta0 = common.initial_weights(cfg, net)
    g = cfg.gains
    kw = dict(alpha1=g.alpha1, alpha2=g.alpha2, alpha3=g.alpha3, k_r=g.k_r, k_f=g.k_f, k_theta=g.k_theta,
              gamma0=g.gamma0, beta0=g.beta0, kappa0=g.kappa0, gamma_min=g.gamma_min, gamma_max=g.gamma_max_value,
              theta_bar=g.theta_bar, proj_eps=g.proj_eps)
    runs = []
    for exact in (True, False):
        ctrl = composite_controller(plant, ref, net, theta0, excitation_gamma=exact, **kw)
        calls = []
        gain = ctrl.adaptation.gain
        job = gain.extremes_job
        gain.extremes_job = lambda x, xt: calls.append(1) or job(x, xt)
        res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, common.sim_options(cfg, ref), noise=common.noise_for(cfg, ref))
        runs.append((res, len(calls)))
    (with_g, n_with), (without, n_without) = runs
    assert n_with == 2 and n_without == 0                     # two 1 s windows in 2 s (200 advances, the last at T)
    assert "lambda_min_gamma" in with_g.diagnostics and "lambda_min_gamma" not in without.diagnostics
    for key in EXCITATION_KEYS + ("lambda_max_gamma_ub", "lambda_min_gamma_lb"):
        np.testing.assert_array_equal(without.diagnostics[key], with_g.diagnostics[key])
    assert np.array_equal(without.u, with_g.u)


def test_background_windows_log_the_same_as_computed_in_the_step_and_pickle():
    """The decompositions run on the diagnostics thread; the log is rebuilt to what the step would have
    logged, bit for bit, and a monitor with windows in flight still pickles (they are finished first)."""
    import pickle

    cfg = _two_link(2.5)
    ref = registry.build_reference(cfg)
    runs = []
    for background in (True, False):
        plant, net = registry.build_plant(cfg), common.build_network(cfg)
        ctrl = common.build_controller(cfg, "composite", plant, ref, network=net,
                                       theta0=common.initial_weights(cfg, net))
        ctrl.excitation = ExcitationMonitor(net.num_params, window=0.5, gain=ctrl.adaptation.gain,
                                            background=background)
        runs.append((simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, common.sim_options(cfg, ref),
                              noise=common.noise_for(cfg, ref)), ctrl))
    (bg, ctrl_bg), (fg, _) = runs
    assert set(bg.diagnostics) == set(fg.diagnostics)
    for key in fg.diagnostics:
        np.testing.assert_array_equal(bg.diagnostics[key], fg.diagnostics[key], err_msg=key)
    assert np.isfinite(bg.diagnostics["lambda_min_gamma"][-1]) and bg.diagnostics["excitation_windows"][-1] == 4
    mon = ctrl_bg.excitation
    rng = np.random.default_rng(0)
    for _ in range(50):                                  # one more window, closed and (maybe) in flight
        mon.add(rng.standard_normal((2, mon.p)), 0.01)
    copy = pickle.loads(pickle.dumps(mon))
    assert copy.windows == mon.windows == 6
    # what each window's work cost where it ran: one time per window, never logged as a value
    work = mon.work_seconds
    assert work.shape == (6,) and np.all(work > 0) and np.all(work < 10.0)
    assert "thread_cpu_s" not in mon.values() and "thread_cpu_s" not in bg.diagnostics
    np.testing.assert_array_equal(copy.last_spectrum, mon.last_spectrum)
    assert mon.values()["excitation_max"] == copy.values()["excitation_max"]


def test_a_failing_decomposition_is_nan_not_a_traceback(monkeypatch):
    """LAPACK that cannot complete a window's decomposition leaves NaN in the log, as non-finite data does,
    on the thread and in the step alike; the loop goes on."""
    import lbdnn.adaptation.diagnostics as diag

    def broken(Z, rows, d, e, resolution, directions):
        raise np.linalg.LinAlgError("did not converge")

    monkeypatch.setattr(diag, "window_tridiagonal", broken)
    for background in (True, False):
        mon = ExcitationMonitor(6, window=0.05, background=background)
        rng = np.random.default_rng(0)
        for _ in range(10):
            mon.add(rng.standard_normal((2, 6)), 0.01)
        diag_log = {"excitation_windows": [1.0], "excitation_max": [0.0], "excitation_min": [0.0],
                    "excitation_rank": [0.0]}
        mon.settle(diag_log)
        assert mon.windows == 2 and np.isnan(diag_log["excitation_max"][0]) and np.isnan(mon.values()["excitation_rank"])


def test_a_forked_child_gets_its_own_diagnostics_thread():
    """A process forked after a window was decomposed on the thread (multiprocessing's default on Linux)
    must not queue its windows to the parent's executor, whose thread it does not have: that would hang."""
    import multiprocessing as mp

    rng = np.random.default_rng(0)
    mon = ExcitationMonitor(5, window=0.05)
    for _ in range(6):
        mon.add(rng.standard_normal((2, 5)), 0.01)
    assert mon.windows == 1 and mon.last_spectrum is not None      # the parent's thread has run
    ctx = mp.get_context("fork")
    with ctx.Pool(1) as pool:
        windows = pool.apply_async(_child_windows).get(timeout=60)
    assert windows == 2


def _child_windows():
    mon = ExcitationMonitor(5, window=0.05)
    rng = np.random.default_rng(1)
    for _ in range(11):
        mon.add(rng.standard_normal((2, 5)), 0.01)
    assert mon.last_spectrum is not None
    return mon.windows


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 9), st.integers(1, 9), st.integers(0, 2 ** 31 - 1))
def test_the_window_gram_is_the_smaller_product_exactly_symmetric(rows, p, seed):
    """``gram_matrix`` of ``gram_rows_of`` (our loops: no BLAS thread pool beside the control loop) is ``ZᵀZ``
    or ``ZZᵀ``, the smaller, to rounding and exactly symmetric — odd sizes (a row paired with itself)
    included."""
    from lbdnn.adaptation.diagnostics import gram_matrix, gram_rows_of

    rows, p = 3 * rows + seed % 3, 2 * p + seed % 2
    Z = np.random.default_rng(seed).standard_normal((rows + 4, p))
    Zr = Z[:rows]
    want = Zr.T @ Zr if rows >= p else Zr @ Zr.T
    A = np.full(want.shape, np.nan)
    gram_matrix(gram_rows_of(Zr), A)
    assert np.array_equal(A, A.T)
    np.testing.assert_allclose(A, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_the_window_buffer_holds_a_window_and_refuses_what_would_not_fit(monkeypatch):
    """A window's row buffer is sized for the whole window at the opening period (growing inside a window
    copies it within one step); one that would not fit in memory — a 1 s window at periods of 1e-3 s for
    p = 20,000 under a 100 MiB limit, or a first period of 1e-300 s (1e300 samples: "Maximum allowed dimension
    exceeded" before; 1e-310, an OverflowError) — is refused with the window, the period and the sizes named."""
    mon = ExcitationMonitor(50, 1.0, 1e-6)
    assert mon.room(2, 1e-3).shape == (2 * 1252, 50)
    for dt in (1e-300, 1e-310):
        with pytest.raises(MemoryError, match=r"excitation diagnostics: a 1 s window at periods of 1e-3[01]0 s"):
            ExcitationMonitor(50, 1.0, 1e-6).room(2, dt)
    monkeypatch.setenv("LBDNN_MEMORY_LIMIT", "100M")
    big = ExcitationMonitor(20000, 1.0, 1e-6)
    with pytest.raises(MemoryError, match=r"1 s window at periods of 0.001 s holds 1,252\+ samples of 2 × 20000 "
                                          r"rows, 764 MiB .* more than the 100 MiB set by LBDNN_MEMORY_LIMIT"):
        big.room(2, 1e-3)
    monkeypatch.setenv("LBDNN_MEMORY_LIMIT", "10G")
    assert big.room(2, 1e-3).shape == (2504, 20000)


@pytest.mark.parametrize("make, field, message", [
    (lambda: ExcitationMonitor(10, background=False).add(np.ones((2, 5000)), 0.01), "H",
     r"must have shape \(N, 10\), got \(2, 5000\)"),
    (lambda: ExcitationMonitor(10, background=False).add(np.ones((2, 3)), 0.01), "H", r"got \(2, 3\)"),
    (lambda: ExcitationMonitor(10).add(np.ones(10), 0.01), "H", r"got \(10,\)"),
    (lambda: ExcitationMonitor(10, window=0.05).add(np.ones((2, 10)), 0.0), "dt", "must be > 0 and finite, got 0.0"),
    (lambda: ExcitationMonitor(10, window=0.05).add(np.ones((2, 10)), float("nan")), "dt", "got nan"),
    (lambda: ExcitationMonitor(10, window=0.05).add(np.ones((2, 10)), -0.01), "dt", "got -0.01"),
    (lambda: ExcitationMonitor(0), "p", "must be an integer ≥ 1"),
    (lambda: ExcitationMonitor(10, window=True), "window", "must be a number, got bool"),
    (lambda: ExcitationMonitor(10, rel_threshold="1e-6"), "rel_threshold", "must be a number, got str"),
    (lambda: ExcitationMonitor(10, rel_threshold=2.0), "rel_threshold", r"must be in \(0, 1\)"),
    (lambda: ExcitationMonitor(10, gain=LeastSquaresGain(5, 1.0, 10.0, 2.0, 1e-5, 4.0)), "gain",
     "is a gain of p = 5 parameters; the monitor is for p = 10"),
])
def test_the_monitor_refuses_what_its_kernels_would_read_or_write_out_of_bounds(make, field, message):
    """An H of 5,000 columns for p = 10 was written past the window's buffer (heap corruption, the process
    aborted); a narrower one left garbage rows; dt = 0 was a ZeroDivisionError, NaN "cannot convert float
    NaN to integer", a negative one NaN rows; a gain of another p gave NaN values silently."""
    from lbdnn.errors import SettingsError

    with pytest.raises(SettingsError, match=rf"^{field}: .*{message}"):
        make()

