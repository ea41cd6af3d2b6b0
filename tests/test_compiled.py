"""The compiled (numba) closed loop against the numpy reference path, and the bench's compiled columns.

numba is in the ``test`` extra: these tests are meant to run (not be skipped) in CI.
"""
import json
from dataclasses import replace

import numpy as np
import pytest

from lbdnn import compiled
from lbdnn.experiments import preset
from lbdnn.experiments.common import build_controller, noise_for, sim_options
from lbdnn.experiments.registry import build_plant, build_reference
from lbdnn.simulator import FeedbackSchedule, simulate


def _close(a, b, tol=1e-10, what=""):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=f"{what}: NaN pattern")
    a, b = np.nan_to_num(a), np.nan_to_num(b)
    scale = max(1.0, float(np.abs(b).max()))
    err = float(np.abs(a - b).max())
    assert err <= tol * scale, f"{what}: max |compiled − numpy| = {err:.3g} (scale {scale:.3g})"


def _cfg(steps, activation="tanh", layers=5, neurons=5, **gains):
    cfg = preset("two-link")
    cfg = replace(cfg, sim=replace(cfg.sim, duration=steps * cfg.sim.dt),
                  network=replace(cfg.network, hidden_layers=layers, neurons=neurons, activation=activation),
                  gains=replace(cfg.gains, **gains))
    return cfg


def _both(cfg, method, opt=None, noisy=True, test_points=None):
    plant, ref = build_plant(cfg), build_reference(cfg)
    noise = noise_for(cfg, ref) if noisy else None
    opt = opt or sim_options(cfg, build_reference(cfg))
    c_np = build_controller(cfg, method, plant, ref)
    r_np = simulate(plant, c_np, ref, cfg.x0, cfg.xd0, opt, noise=noise, test_points=test_points)
    c_nb = build_controller(cfg, method, plant, ref)
    r_nb = compiled.simulate_compiled(plant, c_nb, ref, cfg.x0, cfg.xd0, opt, noise=noise, test_points=test_points)
    return (r_np, c_np), (r_nb, c_nb), noise


def _compare(np_side, nb_side):
    (r_np, c_np), (r_nb, c_nb) = np_side, nb_side
    for name in ("t", "x", "xd", "u", "f_true", "f_est", "x_ref", "xd_ref", "final_state", "theta"):
        _close(getattr(r_nb, name), getattr(r_np, name), what=name)
    np.testing.assert_array_equal(r_nb.lost, r_np.lost)
    assert set(r_nb.diagnostics) == set(r_np.diagnostics)
    for key, val in r_np.diagnostics.items():
        _close(r_nb.diagnostics[key], val, what=key)
    _close(c_nb.theta, c_np.theta, what="controller θ̂")


def test_compiled_composite_matches_numpy_1000_steps_with_noise():
    """x, ẋ, u, θ̂, Γ (and f̂, the diagnostics) agree to 1e-10 over a 1,000-step noisy closed loop."""
    cfg = _cfg(1000)
    np_side, nb_side, noise = _both(cfg, "composite")
    assert noise is not None and np.abs(noise).max() > 0          # the paper preset is noisy (50 dB)
    _compare(np_side, nb_side)
    g_np, g_nb = np_side[1].adaptation.gain, nb_side[1].adaptation.gain
    _close(g_nb.Gamma, g_np.Gamma, what="Γ")
    assert g_nb.updates == g_np.updates == 1000   # one per sample: the last one at t = T (θ̂(T))
    assert g_nb.exact_checks == g_np.exact_checks and g_nb.frozen == g_np.frozen
    _close([g_nb.norm_est, g_nb.ub_max, g_nb.ub_inv], [g_np.norm_est, g_np.ub_max, g_np.ub_inv], what="certificates")
    o_np, o_nb = np_side[1].observer, nb_side[1].observer
    _close(np.r_[o_nb.r_hat, o_nb.integral, o_nb.f_hat], np.r_[o_np.r_hat, o_np.integral, o_np.f_hat], what="observer")


def test_compiled_tracking_matches_numpy():
    cfg = _cfg(1000)
    np_side, nb_side, _ = _both(cfg, "tracking")
    _compare(np_side, nb_side)


@pytest.mark.parametrize("activation", ["sigmoid", "swish"])
def test_compiled_other_activations_and_sizes(activation):
    cfg = _cfg(300, activation=activation, layers=3, neurons=4)
    _compare(*_both(cfg, "composite")[:2])


def test_compiled_exact_check_freeze_and_projection_branches():
    """Tight Γ bounds force the exact-eigenvalue check and freezing; a small θ̄ activates the projection."""
    cfg = _cfg(400, gamma_min=0.2, gamma_max=2.2, theta_bar=4.0, proj_eps=0.5)
    np_side, nb_side, _ = _both(cfg, "composite")
    _compare(np_side, nb_side)
    g_np, g_nb = np_side[1].adaptation.gain, nb_side[1].adaptation.gain
    assert g_np.exact_checks > 0 and g_np.frozen
    assert g_nb.exact_checks == g_np.exact_checks and g_nb.frozen
    assert g_nb.updates == g_np.updates
    _close(g_nb.Gamma, g_np.Gamma, what="Γ")
    a_np, a_nb = np_side[1].adaptation.projection, nb_side[1].adaptation.projection
    assert a_np.active_steps > 0 and a_nb.active_steps == a_np.active_steps


def test_compiled_euler_feedback_loss_and_test_points():
    cfg = _cfg(400)
    opt = replace(sim_options(cfg, build_reference(cfg)), integrator="euler", feedback=FeedbackSchedule(((1.0, 1.5), (2.0, 2.2))),
                  test_every=0.5)
    pts = np.random.default_rng(0).uniform(-0.25, 0.25, size=(20, 4))
    np_side, nb_side, _ = _both(cfg, "composite", opt=opt, test_points=pts)
    _compare(np_side, nb_side)
    assert np_side[0].lost.sum() == 70
    _close(nb_side[0].test_t, np_side[0].test_t, what="test_t")
    _close(nb_side[0].test_err, np_side[0].test_err, what="test_err")


def test_compiled_replay_matches_controller_steps():
    """The bench's timed replay runs the same step as ``controller.step``."""
    cfg = _cfg(200)
    plant, ref = build_plant(cfg), build_reference(cfg)
    ctrl = build_controller(cfg, "composite", plant, ref)
    res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, sim_options(cfg, build_reference(cfg)))
    T, Y = res.t, np.hstack([res.x, res.xd])
    loop = compiled.CompiledLoop(build_controller(cfg, "composite", plant, ref), plant, ref)
    u, t_us = loop.replay(T, Y)
    _close(u, res.u, what="u")
    assert t_us.shape == (len(T),) and np.all(np.isfinite(t_us) & (t_us >= 0))


def test_compiled_rejects_unsupported_combinations():
    cfg = preset("uuv")
    plant, ref = build_plant(cfg), build_reference(cfg)
    with pytest.raises(compiled.UnsupportedError, match="TwoLink|two-link"):
        compiled.CompiledLoop(build_controller(cfg, "composite", plant, ref), plant, ref)
    cfg = _cfg(10)
    plant, ref = build_plant(cfg), build_reference(cfg)
    with pytest.raises(compiled.UnsupportedError, match="LbDNNController"):
        compiled.CompiledLoop(build_controller(cfg, "observer", plant, ref), plant, ref)


def test_compiled_raises_divergence_like_the_simulator():
    from lbdnn.errors import DivergenceError

    cfg = _cfg(100)
    plant, ref = build_plant(cfg), build_reference(cfg)
    opt = replace(sim_options(cfg, build_reference(cfg)), divergence_bound=5.0)
    errs = []
    for sim in (simulate, compiled.simulate_compiled):
        with pytest.raises(DivergenceError) as exc:
            sim(plant, build_controller(cfg, "composite", plant, ref), ref, cfg.x0, cfg.xd0, opt)
        errs.append(exc.value)
    assert errs[0].quantity == errs[1].quantity and errs[0].t == pytest.approx(errs[1].t)


def test_bench_reports_compiled_null_without_numba(monkeypatch, tmp_path, capsys):
    from lbdnn.cli import main

    monkeypatch.setattr(compiled, "available", lambda: False)
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--cases", "two-link-5x5", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    case = data["cases"][0]
    assert case["compiled_step_us_median"] is None and case["compiled_sim_100s_s"] is None
    assert case["compiled_sim_100s_s_no_excitation"] is None
    assert data["compiled"]["available"] is False
    assert "numba is not importable" in capsys.readouterr().out


def test_bench_reports_compiled_timings(tmp_path):
    from lbdnn.cli import main

    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--cases", "two-link-5x5,uuv-5x5", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    tl, uuv = data["cases"]
    assert tl["compiled_step_us_median"] > 0 and tl["compiled_sim_100s_s"] > 0
    assert tl["compiled_sim_100s_s_no_excitation"] > 0
    assert uuv["compiled_step_us_median"] is None and "two-link" in uuv["compiled_note"]
    assert data["compiled"]["available"] is True and data["compiled"]["compile_s"] >= 0


@pytest.mark.parametrize("tight", [False, True], ids=["default", "exact-check-freeze-projection"])
def test_compiled_step_matches_numpy_controller_step(tight):
    """``CompiledLoop.step`` called sample by sample (noise, feedback loss) equals ``controller.step``.

    The compiled kernel defers each accepted rank-n update of Γ into the next step's pass over Γ;
    this checks u at every step and, after ``write_back``, Γ, θ̂, the certificates and the excitation
    diagnostics (three windows close, each reading Γ itself) against the numpy controller.
    """
    gains = dict(gamma_min=0.2, gamma_max=2.2, theta_bar=4.0, proj_eps=0.5) if tight else {}
    cfg = _cfg(350, **gains)
    plant, ref = build_plant(cfg), build_reference(cfg)
    opt = replace(sim_options(cfg, build_reference(cfg)), feedback=FeedbackSchedule(((1.2, 1.5),)))
    res = simulate(plant, build_controller(cfg, "composite", plant, ref), ref, cfg.x0, cfg.xd0, opt,
                   noise=noise_for(cfg, ref))
    meas = [None if lost else np.r_[x, xd] for x, xd, lost in zip(res.x, res.xd, res.lost)]
    assert sum(m is None for m in meas) == 30
    c_np = build_controller(cfg, "composite", plant, ref)
    c_nb = build_controller(cfg, "composite", plant, ref)
    loop = compiled.CompiledLoop(c_nb, plant, ref)
    u_np = np.array([c_np.step(t, y) for t, y in zip(res.t, meas)])
    u_nb = np.array([loop.step(t, y) for t, y in zip(res.t, meas)])
    _close(u_nb, u_np, what="u")
    loop.write_back()
    g_np, g_nb = c_np.adaptation.gain, c_nb.adaptation.gain
    _close(g_nb.Gamma, g_np.Gamma, what="Γ")
    _close(c_nb.adaptation.theta, c_np.adaptation.theta, what="θ̂")
    _close([g_nb.norm_est, g_nb.ub_max, g_nb.ub_inv], [g_np.norm_est, g_np.ub_max, g_np.ub_inv], what="certificates")
    assert (g_nb.updates, g_nb.exact_checks, g_nb.frozen) == (g_np.updates, g_np.exact_checks, g_np.frozen)
    if tight:
        assert g_np.exact_checks > 0 and g_np.frozen and c_np.adaptation.projection.active_steps > 0
    v_np, v_nb = c_np.excitation.values(), c_nb.excitation.values()
    assert v_np["excitation_windows"] == v_nb["excitation_windows"] == 3
    for key in v_np:
        _close(v_nb[key], v_np[key], what=key)


def _loop_and_controller(steps=10, **gains):
    cfg = _cfg(steps, **gains)
    plant, ref = build_plant(cfg), build_reference(cfg)
    return cfg, compiled.CompiledLoop(build_controller(cfg, "composite", plant, ref), plant, ref), \
        build_controller(cfg, "composite", plant, ref)


def test_compiled_step_rejects_bad_input_exactly_as_the_numpy_controller():
    """Same error type and message as ``LbDNNController.step``, nothing changes, and the loop goes on."""
    from lbdnn.errors import MeasurementError

    cfg, loop, c_np = _loop_and_controller()
    y = np.r_[cfg.x0, cfg.xd0]
    np.testing.assert_allclose(loop.step(0.0, y), c_np.step(0.0, y), rtol=1e-12)
    bad = [(0.01, y[:3]), (0.01, np.r_[np.nan, y[1:]]), (0.01, [1.0, "a", 0.0, 0.0]), (0.01, [[1.0], [2.0, 3.0]]),
           (0.0, y), (float("nan"), y), ("0.01", y), (True, y), (None, y), (np.array([0.01]), y), (10 ** 400, y),
           (0.01, np.r_[y, 0.0].astype(np.float32))]
    for t, meas in bad:
        with pytest.raises(MeasurementError) as e_np:
            c_np.step(t, meas)
        with pytest.raises(MeasurementError) as e_nb:
            loop.step(t, meas)
        assert str(e_nb.value) == str(e_np.value), (t, meas)
    # nothing changed: both go on to the same u (a list and an int time take the slow path, same result)
    np.testing.assert_allclose(loop.step(0.01, list(y)), c_np.step(0.01, list(y)), rtol=1e-10)
    np.testing.assert_allclose(loop.step(1, y), c_np.step(1, y), rtol=1e-10)


def test_compiled_step_failure_needs_reset():
    from lbdnn.errors import ControllerError, LbdnnError

    cfg, loop, _ = _loop_and_controller()
    y = np.r_[cfg.x0, cfg.xd0]
    loop.step(0.0, y)
    loop.theta[:] = np.nan                     # a broken state: the next step's computation fails
    with pytest.raises(LbdnnError) as first:
        loop.step(0.01, y)
    assert "0.01" in str(first.value)
    with pytest.raises(ControllerError, match="call reset"):
        loop.step(0.02, y)
    loop.reset()
    assert np.all(np.isfinite(loop.step(0.0, y)))


def test_compiled_step_hands_over_to_the_numpy_controller_and_write_back_is_idempotent():
    """Compiled steps, write_back (twice), then controller.step: the same u as numpy all along."""
    cfg, loop, c_ref = _loop_and_controller(gamma_min=0.2, gamma_max=2.2, theta_bar=4.0, proj_eps=0.5)
    plant, ref = build_plant(cfg), build_reference(cfg)
    res = simulate(plant, build_controller(cfg, "composite", plant, ref), ref, cfg.x0, cfg.xd0,
                   replace(sim_options(cfg, build_reference(cfg)), duration=3.0, feedback=FeedbackSchedule(((1.0, 1.2),))))
    meas = [None if lost else np.r_[x, xd] for x, xd, lost in zip(res.x, res.xd, res.lost)]
    u_ref = np.array([c_ref.step(t, m) for t, m in zip(res.t, meas)])
    for cut in (150, 110):                     # hand over after a closed-loop sample, and during the outage
        loop.reset()
        u1 = [loop.step(t, m) for t, m in zip(res.t[:cut], meas[:cut])]
        loop.write_back()
        loop.write_back()
        ctrl = loop.controller
        assert ctrl.adaptation.projection.active_steps == loop._active0 + int(loop.ist[6]) > 0
        u2 = [ctrl.step(t, m) for t, m in zip(res.t[cut:], meas[cut:])]
        _close(np.array(u1 + u2), u_ref, what=f"u, handover at sample {cut}")
        _close(ctrl.adaptation.gain.Gamma, c_ref.adaptation.gain.Gamma, what="Γ")
        with pytest.raises(Exception, match="increase"):
            ctrl.step(float(res.t[cut - 1]), meas[0])


def test_compiled_replay_after_step_keeps_the_open_excitation_window():
    cfg, loop, c_np = _loop_and_controller()
    plant, ref = build_plant(cfg), build_reference(cfg)
    res = simulate(plant, build_controller(cfg, "composite", plant, ref), ref, cfg.x0, cfg.xd0,
                   replace(sim_options(cfg, build_reference(cfg)), duration=1.5))
    T, Y = res.t, np.hstack([res.x, res.xd])
    for k in range(20):
        loop.step(T[k], Y[k])
        c_np.step(T[k], Y[k])
    loop.replay(T[20:], Y[20:])
    for k in range(20, len(T)):
        c_np.step(T[k], Y[k])
    loop.write_back()
    v_np, v_nb = c_np.excitation.values(), loop.controller.excitation.values()
    assert v_np["excitation_windows"] == 1
    for key in v_np:
        _close(v_nb[key], v_np[key], what=key)


@pytest.mark.parametrize("n,p", [(2, 157), (2, 10), (2, 3), (2, 12), (1, 9), (3, 14)])
@pytest.mark.parametrize("deferred", [True, False])
def test_gamma_pass_kernel_against_numpy(n, p, deferred):
    """The single pass over Γ: deferred update written, then ΓHᵀ, Γy, Γv of the updated Γ (any n, any p mod 4)."""
    kern = compiled._kernels()["gamma_pass"]
    rng = np.random.default_rng(p + 10 * n)
    A = rng.standard_normal((p, p))
    G = A @ A.T / p + np.eye(p)
    Wt, H = rng.standard_normal((n, p)) * 0.1, rng.standard_normal((n, p))
    y, v = rng.standard_normal(p), rng.standard_normal(p)
    inv_a = 1.0 / 0.97
    G_ref = (G - Wt.T @ Wt) * inv_a if deferred else G.copy()
    Kt, Gy, Gv = np.empty((n, p)), np.empty(p), np.empty(p)
    Gk, Wk = G.copy(), Wt.copy()
    kern(Gk, Wk, inv_a, deferred, H, y, v, Kt, Gy, Gv)
    _close(Gk, G_ref, tol=1e-13, what="Γ after the pass")
    _close(Kt, (G_ref @ H.T).T, tol=1e-13, what="K")
    _close(Gy, G_ref @ y, tol=1e-13, what="Γy")
    _close(Gv, G_ref @ v, tol=1e-13, what="Γv")
