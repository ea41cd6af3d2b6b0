"""The UUV experiment with intermittent loss of feedback (SPEC §6–§9): freezing, NaN-as-lost, CLI end to end."""
import json

import numpy as np
import pytest

from lbdnn.cli import main
from lbdnn.experiments import preset
from lbdnn.controllers.base import apply_g_pinv
from lbdnn.experiments import common, registry
from lbdnn.experiments.uuv import METRIC_KEYS, PAPER_TABLE_III, metrics, table

DT = 0.01


def _composite():
    cfg = preset("uuv", "paper")
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    net = common.build_network(cfg)
    ctrl = common.build_controller(cfg, "composite", plant, ref, network=net, theta0=common.initial_weights(cfg, net))
    return cfg, plant, ref, ctrl


def _state(ctrl):
    a, obs = ctrl.adaptation, ctrl.observer
    return [a.theta.copy(), a.gain.Gamma.copy(), obs.r_hat.copy(), obs.integral.copy(), obs.f_hat.copy()]


def _measure(plant, ref, t, X):
    """A plausible measurement: the reference, offset (the vehicle off its path)."""
    xr, vr, _ = ref(t)
    return np.concatenate((xr, vr)) + X


def test_loss_freezes_theta_gamma_and_observer():
    cfg, plant, ref, ctrl = _composite()
    off = np.concatenate((np.full(6, 0.05), np.full(6, -0.02)))
    k = 0
    for _ in range(20):                              # closed loop: the states move
        ctrl.step(k * DT, _measure(plant, ref, k * DT, off))
        k += 1
    before = _state(ctrl)
    ctrl.step(k * DT, _measure(plant, ref, k * DT, off))
    k += 1
    moved = _state(ctrl)
    assert not np.array_equal(before[0], moved[0]) and not np.array_equal(before[1], moved[1])
    assert not np.array_equal(before[2], moved[2])
    frozen = None
    for _ in range(15):                              # feedback lost
        t = k * DT
        u = ctrl.step(t, None)
        if frozen is None:   # the first lost sample applies the last feedback sample's update: θ̂(t_loss)
            frozen = _state(ctrl)
            assert not np.array_equal(moved[0], frozen[0])
        xr, vr, ar = ref(t)
        phi = ctrl.network.forward(np.concatenate((xr, vr)), ctrl.adaptation.theta)
        np.testing.assert_allclose(u, apply_g_pinv(plant.g(xr, vr), ar - phi, t), rtol=1e-12, atol=1e-9)
        for a, b in zip(frozen, _state(ctrl)):
            np.testing.assert_array_equal(a, b)
        k += 1
    # first sample back: it resumes from the frozen state (the outage's samples never advance it) …
    ctrl.step(k * DT, _measure(plant, ref, k * DT, off))
    k += 1
    for a, b in zip(frozen[:2], _state(ctrl)[:2]):
        np.testing.assert_array_equal(a, b)
    # … and the next one advances it again
    ctrl.step(k * DT, _measure(plant, ref, k * DT, off))
    assert not np.array_equal(frozen[0], ctrl.adaptation.theta)


@pytest.mark.parametrize("method", ["composite", "observer", "pd"])
def test_nan_measurement_switches_to_open_loop_and_back(method):
    cfg = preset("uuv", "paper")
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    net = common.build_network(cfg)
    ctrl = common.build_controller(cfg, method, plant, ref, network=net, theta0=common.initial_weights(cfg, net))
    ctrl.nan_is_lost = True
    off = np.concatenate((np.full(6, 0.05), np.zeros(6)))
    for k in range(5):
        ctrl.step(k * DT, _measure(plant, ref, k * DT, off))
    t = 5 * DT
    u_nan = ctrl.step(t, np.full(12, np.nan))
    xr, vr, ar = ref(t)
    if method == "composite":
        ar = ar - ctrl.network.forward(np.concatenate((xr, vr)), ctrl.adaptation.theta)
    np.testing.assert_allclose(u_nan, apply_g_pinv(plant.g(xr, vr), ar, t), rtol=1e-12, atol=1e-9)
    # back to feedback: the closed-loop law (it reacts to the offset, unlike the open-loop input)
    t = 6 * DT
    u_back = ctrl.step(t, _measure(plant, ref, t, off))
    xr, vr, ar = ref(t)
    u_open = apply_g_pinv(plant.g(xr, vr), ar, t)
    assert np.all(np.isfinite(u_back)) and np.linalg.norm(u_back - u_open) > 1.0
    # an infinite entry is an error, not a loss
    from lbdnn.errors import MeasurementError

    bad = _measure(plant, ref, 7 * DT, off)
    bad[3] = np.inf
    with pytest.raises(MeasurementError):
        ctrl.step(7 * DT, bad)


def test_metrics_and_table_on_a_synthetic_log():
    from lbdnn.plants import UUV
    from lbdnn.results import SimulationResult

    n = 4
    t = np.arange(n) * DT
    x = np.zeros((n, 6))
    x_ref = np.zeros((n, 6))
    x_ref[:, 0] = 3.0          # position error 3 m
    x_ref[:, 5] = 0.4          # angular error 0.4 rad
    u = np.tile([3.0, 0, 4.0, 0, 0, 1.0], (n, 1))
    f = np.zeros((n, 6))
    f_est = np.tile([0, 0, 1.0, 0, 2.0, 0], (n, 1))
    lost = np.array([False, True, True, False])
    x_ref[1:3, 0] = 1.0
    res = SimulationResult(method="composite", t=t, x=x, xd=x.copy(), x_ref=x_ref, xd_ref=x.copy(), u=u,
                           f_true=f, f_est=f_est, lost=lost)

    class C:
        plant = UUV()

    met = metrics(res, preset("uuv"), C())
    assert set(met) == set(METRIC_KEYS)
    assert met["e_pos_rms"] == pytest.approx(np.sqrt((9 + 1 + 1 + 9) / 4))
    assert met["e_ang_rms"] == pytest.approx(0.4)
    assert met["u_lin_rms"] == pytest.approx(5.0) and met["u_ang_rms"] == pytest.approx(1.0)   # J = I at η = 0
    assert met["f_lin_rms"] == pytest.approx(1.0) and met["f_ang_rms"] == pytest.approx(2.0)
    assert met["e_pos_rms_lost"] == pytest.approx(1.0) and met["e_ang_rms_lost"] == pytest.approx(0.4)
    # while feedback is denied (samples 1, 2) the estimate is off by 5 (linear) and 3 (angular)
    res.f_est = f_est.copy()
    res.f_est[1:3] = [0, 0, 5.0, 3.0, 0, 0]
    met = metrics(res, preset("uuv"), C())
    assert met["f_lin_rms_lost"] == pytest.approx(5.0) and met["f_ang_rms_lost"] == pytest.approx(3.0)
    assert met["f_lin_rms"] == pytest.approx(np.sqrt((1 + 25 + 25 + 1) / 4))
    assert "RMS linear estimation error norm, feedback denied (m/s²) | 5.000" in table(preset("uuv"), {"composite": met})
    res.lost = None
    met = metrics(res, preset("uuv"), C())
    assert met["f_lin_rms_lost"] is None and met["f_ang_rms_lost"] is None
    res.lost = lost
    res.f_est = None
    met = metrics(res, preset("uuv"), C())
    assert met["f_lin_rms"] is None and met["f_ang_rms"] is None and met["f_lin_rms_lost"] is None
    md = table(preset("uuv"), {"composite": met, "mpc": {"diverged": True}})
    assert "0.152" in md and "diverged" in md and "differently scaled" in md
    assert set(PAPER_TABLE_III) == {"composite", "tracking", "observer", "pd", "mpc"}


def _check_run(out, methods):
    m = json.loads((out / "metrics.json").read_text())
    assert m["experiment"] == "uuv" and set(m["methods"]) == set(methods)
    for meth in methods:
        got = m["methods"][meth]
        assert not got["diverged"]
        assert set(METRIC_KEYS) <= set(got)
        for k in METRIC_KEYS:
            if meth == "pd" and k.startswith("f_"):
                assert got[k] is None
            else:
                assert isinstance(got[k], float) and np.isfinite(got[k])
    table_md = (out / "table.md").read_text()
    # a 6 s run is not the paper's experiment: no paper column, the changed settings named instead
    assert "Composite" in table_md and "0.152" not in table_md and "`sim.duration = 6.0`" in table_md
    for stem in ("figure2", "figure3", "trajectory3d"):
        assert (out / f"{stem}.png").read_bytes()[:4] == b"\x89PNG"
        assert (out / f"{stem}.pdf").read_bytes()[:4] == b"%PDF"
    return m


METHODS = ["composite", "tracking", "observer", "pd"]


def test_cli_run_uuv_duration(tmp_path):
    """``--duration 6`` keeps the preset's loss intervals inside the run (cut at its end); no skip if it does not."""
    out = tmp_path / "o"
    rc = main(["run", "uuv", "--duration", "6", "--methods", ",".join(METHODS), "--out", str(out), "--no-progress"])
    assert rc == 0
    m = _check_run(out, METHODS)
    assert m["config"]["sim"]["duration"] == 6.0


def test_cli_run_uuv_toml(tmp_path):
    """The same 6 s run from a settings file with the loss intervals cut to the run ([5, 6) only)."""
    cfg = tmp_path / "u.toml"
    cfg.write_text('experiment = "uuv"\nmethods = ["' + '", "'.join(METHODS) + '"]\n'
                   "[sim]\nduration = 6.0\nfeedback_loss = [[5.0, 6.0]]\n")
    out = tmp_path / "o"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 0
    m = _check_run(out, METHODS)
    assert m["config"]["sim"]["feedback_loss"] == [[5.0, 6.0]]
    got = m["methods"]["composite"]
    assert got["e_pos_rms_lost"] < got["e_pos_rms"]   # the initial transient dominates a 6 s run
