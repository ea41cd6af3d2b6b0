"""The authors' discretization as an option (``gains.adaptation_step``, ``gains.observer_timing``).

The oracle is a closed loop written here in plain numpy in the order of the authors' MATLAB code, sample by
sample: e, r and Φ, Φ' from the measurement; ``E = f̂ − Φ`` with the f̂ formed at the end of the previous
sample; ``β = β0 (1 − ‖Γ‖₂/κ0)`` with ``np.linalg.norm(Γ, 2)``, ``Γ ← Γ + Δt (βΓ − ΓΦ'ᵀΦ'Γ)``, then
``θ̂ ← θ̂ + Δt (−k_θ Γθ̂ + ΓΦ'ᵀ(r + α3 E))`` with the new Γ; ``u`` with the Φ before the update; the plant;
then the observer's Euler step and ``f̂ = k_f (r − r̂) + ∫``.  Only the network (Φ, Φ'), the plant's f, g
and the reference are lbdnn's: what is checked is the discretization of the laws.
"""
import dataclasses
import re

import numpy as np
import pytest

from lbdnn.adaptation.composite import CompositeAdaptation, EulerCompositeAdaptation
from lbdnn.cli import main
from lbdnn.config import Gains
from lbdnn.errors import SettingsError
from lbdnn.experiments import common, from_dict
from lbdnn.experiments.runner import prepare, run_method
from lbdnn.simulator import simulate

STEPS = 300


def _cfg(experiment, steps=STEPS, **gains):
    sim = {"duration": steps * 0.01}
    if experiment == "uuv":
        sim["feedback_loss"] = []
    return from_dict({"experiment": experiment, "sim": sim, "gains": gains})


def _rk4(plant, X, u, dt, sub):
    n, h = plant.n, dt / sub

    def d(Z):
        return np.concatenate((Z[n:], plant.accel(Z[:n], Z[n:], u)))

    for _ in range(sub):
        k1 = d(X)
        k2 = d(X + h / 2 * k1)
        k3 = d(X + h / 2 * k2)
        k4 = d(X + h * k3)
        X = X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return X


def authors_loop(cfg, ctx, method, observer_timing):
    """u at every sample, θ̂(T) and Γ(T) of the authors' order of operations (module docstring).

    ``method``: ``composite`` (Euler Γ and θ̂ steps) or ``observer`` (``u`` with ``w = f̂``).
    ``observer_timing``: ``previous-sample`` (the authors') or ``same-sample`` (f̂ formed from the r of the
    sample where it is used)."""
    g_, dt, sub = cfg.gains, cfg.sim.dt, cfg.sim.substeps
    plant, ref, net, noise = ctx["plant"], ctx["reference"], ctx["network"], ctx["noise"]
    a1, a2, a3, kr, kf, kth = g_.alpha1, g_.alpha2, g_.alpha3, g_.k_r, g_.k_f, g_.k_theta
    n = plant.n
    theta = ctx["theta0"].copy()
    Gamma = g_.gamma0 * np.eye(theta.size)
    X = np.array(cfg.x0 + cfg.xd0, dtype=float)
    us = []
    for k in range(int(round(cfg.sim.duration / dt))):
        t = k * dt
        Y = X + noise[k]
        x, xd = Y[:n], Y[n:]
        xr, vr, ar = ref(t)
        e = x - xr
        r = (xd - vr) + a1 * e
        if k == 0:
            r_hat, f_hat, integral = r.copy(), np.zeros(n), np.zeros(n)
        elif observer_timing == "same-sample":
            f_hat = kf * (r - r_hat) + integral
        g = plant.g(x, xd)
        if method == "composite":
            Phi, H = net.forward_and_jacobian(Y, theta)
            E = f_hat - Phi
            beta = g_.beta0 * (1 - np.linalg.norm(Gamma, 2) / g_.kappa0)
            Gamma = Gamma + dt * (beta * Gamma - Gamma @ (H.T @ H) @ Gamma)
            theta = theta + dt * (-kth * Gamma @ theta + Gamma @ H.T @ (r + a3 * E))
            w = Phi
        else:
            w = f_hat
        u = np.linalg.solve(g, ar - w - (a1 + kr) * r + (a1 ** 2 - 1) * e)
        us.append(u)
        X = _rk4(plant, X, u, dt, sub)
        r_hat_dot = g @ u - ar + f_hat + a2 * (r - r_hat) + a1 * (r - a1 * e)
        integral_dot = (kf * a2 + 1) * (r - r_hat)
        r_hat = r_hat + dt * r_hat_dot
        integral = integral + dt * integral_dot
        if observer_timing == "previous-sample":
            f_hat = kf * (r - r_hat) + integral
    return np.array(us), theta, Gamma


def lbdnn_loop(cfg, ctx, method):
    ctrl = common.build_controller(cfg, method, ctx["plant"], ctx["reference"], theta0=ctx["theta0"],
                                   network=common.build_network(cfg))
    res = simulate(ctx["plant"], ctrl, ctx["reference"], cfg.x0, cfg.xd0, common.sim_options(cfg, ctx["reference"]),
                   noise=ctx["noise"])
    return res, ctrl


def _close(a, b, tol):
    scale = max(1.0, float(np.abs(b).max()))
    np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale)


#: Agreement of u, θ̂(T), Γ(T) relative to their largest entry.  UUV with the same-sample timing: over samples
#: 29–37 the explicit θ̂ step is locally unstable (Δt α3 λ_max(Γ⁺Φ'ᵀΦ') reaches 6.9 > 2), which amplifies the
#: rounding differences (‖Γ‖₂ by SVD here, by eigvalsh in lbdnn; Γ(Φ'ᵀΦ')Γ here, KKᵀ there) from 1e−15 to
#: 1e−10; the other cases stay at 1e−12.
TOL = {("uuv", "same-sample"): 1e-9}


@pytest.mark.parametrize("experiment", ["two-link", "uuv"])
@pytest.mark.parametrize("timing", ["previous-sample", "same-sample"])
def test_euler_step_reproduces_the_authors_order(experiment, timing):
    cfg = _cfg(experiment, adaptation_step="euler", observer_timing=timing)
    ctx = prepare(cfg)
    assert np.abs(ctx["noise"]).max() > 0                     # a noisy run
    us, theta, Gamma = authors_loop(cfg, ctx, "composite", timing)
    res, ctrl = lbdnn_loop(cfg, ctx, "composite")
    assert type(ctrl.adaptation) is EulerCompositeAdaptation
    assert ctrl.adaptation.projection.active_steps == 0       # the authors' code has no projection: it must not act
    tol = TOL.get((experiment, timing), 1e-12)
    _close(res.u[:28], us[:28], 1e-12)
    _close(res.u, us, tol)
    _close(res.theta, theta, tol)
    _close(ctrl.adaptation.gain.Gamma, Gamma, tol)
    # and the exact (default) step is a different discretization: the check above can fail
    exact, _ = lbdnn_loop(dataclasses.replace(cfg, gains=dataclasses.replace(cfg.gains, adaptation_step="exact")),
                          ctx, "composite")
    assert np.abs(exact.theta - theta).max() > 1e-6


@pytest.mark.parametrize("experiment", ["two-link", "uuv"])
def test_previous_sample_observer_timing_equals_the_oracle(experiment):
    cfg = _cfg(experiment, observer_timing="previous-sample")
    ctx = prepare(cfg)
    us, _, _ = authors_loop(cfg, ctx, "observer", "previous-sample")
    res, ctrl = lbdnn_loop(cfg, ctx, "observer")
    assert ctrl.observer.timing == "previous-sample"
    _close(res.u, us, 1e-12)
    same, _ = lbdnn_loop(dataclasses.replace(cfg, gains=dataclasses.replace(cfg.gains, observer_timing="same-sample")),
                         ctx, "observer")
    us_same, _, _ = authors_loop(cfg, ctx, "observer", "same-sample")
    _close(same.u, us_same, 1e-12)                            # the default timing, against the same oracle
    assert np.abs(same.u - res.u).max() > 1e-6                # and the two timings differ


def test_defaults_are_the_exact_step_and_same_sample_timing():
    """The defaults are unchanged (tests/test_golden.py pins their numbers to 1e-10)."""
    g = Gains()
    assert (g.adaptation_step, g.observer_timing) == ("exact", "same-sample")
    cfg = _cfg("two-link", steps=10)
    ctx = prepare(cfg)
    ctrl = common.build_controller(cfg, "composite", ctx["plant"], ctx["reference"], theta0=ctx["theta0"],
                                   network=ctx["network"])
    assert type(ctrl.adaptation) is CompositeAdaptation and ctrl.observer.timing == "same-sample"


LOSES_DEFINITENESS = {"adaptation_step": "euler", "gamma0": 5.0, "kappa0": 10.0}


def test_euler_loss_of_definiteness_is_a_divergence_naming_the_step():
    """With Γ(0) = 5 I the explicit step ``Γ + Δt(βΓ − ΓΦ'ᵀΦ'Γ)`` is indefinite as soon as
    ``Δt λ(Γ) ‖Φ'‖² > 1 + Δtβ`` in some direction; the exact step runs on."""
    cfg = _cfg("two-link", steps=100, **LOSES_DEFINITENESS)
    res, met = run_method(cfg, "composite")
    assert res is None and met["diverged"] is True
    assert 'λ_min(Γ) after the explicit-Euler Γ step (gains.adaptation_step = "euler")' in met["error"]
    t = float(re.match(r"simulation diverged at t = ([0-9.]+) s: ", met["error"]).group(1))
    assert 0.0 < t < 0.2, met["error"]                         # within the first 20 samples
    ok, met = run_method(dataclasses.replace(cfg, gains=dataclasses.replace(cfg.gains, adaptation_step="exact")),
                         "composite")
    assert ok is not None and not met["diverged"]


def test_euler_divergence_through_the_cli_has_no_traceback(tmp_path, capsys):
    toml = tmp_path / "euler.toml"
    toml.write_text('methods = ["composite"]\n[sim]\nduration = 0.5\n[gains]\nadaptation_step = "euler"\n'
                    'gamma0 = 5.0\nkappa0 = 10.0\n')
    assert main(["run", str(toml), "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    captured = capsys.readouterr()
    text = captured.out + captured.err
    assert "explicit-Euler Γ step" in text and "diverged" in text and "Traceback" not in text


def test_ten_by_ten_euler_keeps_gamma_definite_early():
    """The 10×10 network at α3 = 20 (p = 1062): the authors' order (Γ first, the new Γ in the θ̂ step)
    survives t = 0 and its Γ stays positive definite over the first 0.3 s.  Over 100 s (too long for a
    test: ≈ 90 ms a sample) it loses definiteness at t = 41.37 s and is reported so (docs/reproducing.md)."""
    cfg = from_dict({"sim": {"duration": 0.3}, "network": {"hidden_layers": 10, "neurons": 10},
                     "gains": {"adaptation_step": "euler"}})
    ctx = prepare(cfg)
    res, ctrl = lbdnn_loop(cfg, ctx, "composite")
    assert ctrl.adaptation.gain.exact_eigenvalues()[0] > 0
    assert np.all(np.isfinite(res.theta))


@pytest.mark.parametrize(("field", "value"), [("adaptation_step", "implicit"), ("adaptation_step", 1),
                                              ("observer_timing", "next-sample"), ("observer_timing", True)])
def test_invalid_choices_name_the_field(field, value):
    with pytest.raises(SettingsError) as info:
        from_dict({"gains": {field: value}})
    assert info.value.field == f"gains.{field}"


def test_euler_kernels_compiled_equal_eager():
    """``fast=False`` runs the same kernels eagerly in Python (the reference engine)."""
    from lbdnn.adaptation import BallProjection
    from lbdnn.adaptation.least_squares import EulerGain

    rng = np.random.default_rng(3)
    p, n = 12, 2
    theta0 = rng.uniform(-0.5, 0.5, p)
    laws = [EulerCompositeAdaptation(theta0, EulerGain(p, 1.0, 10.0, 2.0, 1e-5, 4.0, fast=f), 20.0, 1e-4,
                                     BallProjection(100.0, 1.0), fast=f) for f in (True, False)]
    for _ in range(20):
        H, r, E = 0.5 * rng.normal(size=(n, p)), rng.normal(size=n), rng.normal(size=n)
        for law in laws:
            law.update(0.01, H, r, E)
    np.testing.assert_allclose(laws[0].theta, laws[1].theta, rtol=0, atol=1e-13)
    np.testing.assert_allclose(laws[0].gain.Gamma, laws[1].gain.Gamma, rtol=0, atol=1e-13)
    ev = np.linalg.eigvalsh(laws[0].gain.Gamma)
    np.testing.assert_allclose(laws[0].gain.exact_eigenvalues(), ev, rtol=0, atol=1e-13)
    assert laws[0].gain.ub_max == pytest.approx(np.linalg.norm(laws[0].gain.Gamma, 2), rel=1e-14)


def test_previous_sample_timing_through_feedback_loss():
    """After an outage the f̂ formed at the last sample with feedback is the one used (as the authors' code)."""
    cfg = from_dict({"experiment": "uuv", "sim": {"duration": 2.0, "feedback_loss": [[1.0, 1.5]]},
                     "gains": {"observer_timing": "previous-sample", "adaptation_step": "euler"}})
    for method in ("composite", "observer"):
        res, met = run_method(cfg, method)
        assert not met["diverged"] and res.lost.sum() == 50 and np.all(np.isfinite(res.u))



def test_the_euler_gain_refuses_a_period_it_would_not_split():
    """A sample 50 s after the last with adaptation_step = "euler": one Euler step over it left Γ's bounds
    silently (λ_max 140–251, κ0 = 2); the exact step splits such a period, the authors' discretization
    cannot — refused, naming the step, on both step paths."""
    import dataclasses as dc

    import numpy as np

    from lbdnn.errors import ControllerError
    from lbdnn.experiments import common, registry
    from lbdnn.experiments.registry import preset

    cfg = preset("two-link", "paper")
    cfg = dc.replace(cfg, gains=dc.replace(cfg.gains, adaptation_step="euler"))
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    y = np.array([0.2, -0.1, 0.0, 0.1])
    for compiled in (True, False):
        ctrl = common.build_controller(cfg, "composite", plant, ref)
        ctrl.compiled_step = compiled
        ctrl.step(0.0, y)
        ctrl.step(0.01, y)                          # β0 Δt = 0.1: taken
        with pytest.raises(ControllerError, match=r"step 2 .* β0 · Δt > 1, which this discretization does not split"):
            ctrl.step(50.0, y)
