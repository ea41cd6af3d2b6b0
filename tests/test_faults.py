"""Hostile inputs and faults: each fault model provokes its effect, clear errors, nothing lost (issue 7)."""
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from lbdnn.config import ExperimentConfig
from lbdnn.experiments import from_dict, load_toml, preset
from lbdnn.controllers import PDController
from lbdnn.errors import DivergenceError, LbdnnError, SettingsError
from lbdnn.experiments import common
from lbdnn.experiments.runner import prepare, run_experiment, run_method
from lbdnn.faults import Actuator, Drift, Dropout, FaultConfig, Spikes, StuckSensor
from lbdnn.plants import UUV, TwoLink, TwoLinkParams, UUVParams
from lbdnn.references import TwoLinkReference
from lbdnn.results import SimulationResult
from lbdnn.simulator import SimulationOptions, simulate

DT = 0.01


def cfg_with(faults=None, duration=3.0, **sim):
    cfg = preset("two-link", "paper")
    return dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, duration=duration, **sim),
                               faults=faults or FaultConfig())


def run(method, faults, duration=3.0, **sim):
    cfg = cfg_with(faults, duration, **sim)
    ctx = prepare(cfg)
    res, met = run_method(cfg, method, context=ctx)
    return res, met, cfg, ctx


# ----------------------------------------------------------------------------- settings

def test_default_is_no_fault_and_the_run_is_unchanged():
    cfg = preset("two-link", "paper")
    assert cfg.faults == FaultConfig() and not cfg.faults.active
    a = run("pd", None, duration=1.0)[0]
    b = run("pd", FaultConfig(spikes=Spikes(probability=0.5, magnitude=0.0)), duration=1.0)[0]   # inactive
    np.testing.assert_array_equal(a.u, b.u)
    assert a.faults == {} and a.u_cmd is None and a.y is None


def test_fault_free_settings_are_saved_as_before():
    """No [faults] section in a fault-free run's saved settings (sweep run keys unchanged); a faulty one has it."""
    cfg = preset("two-link", "paper")
    assert "faults" not in cfg.to_dict()
    faulty = dataclasses.replace(cfg, faults=FaultConfig(dropout=Dropout(probability=0.1)))
    assert faulty.to_dict()["faults"]["dropout"]["probability"] == 0.1


def test_every_fault_setting_has_a_docstring():
    from test_docs import documented_fields

    for cls in (FaultConfig, Dropout, Spikes, StuckSensor, Actuator, Drift, SimulationOptions, SimulationResult):
        missing = {f.name for f in dataclasses.fields(cls)} - documented_fields(cls)
        assert not missing, f"{cls.__name__}: {sorted(missing)}"


def test_toml_faults_table(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[faults.dropout]\nprobability = 0.2\nintervals = [[1.0, 2.0]]\nmode = "nan"\n'
                 '[faults.spikes]\nprobability = 0.01\nmagnitude = 0.1\nunits = "absolute"\n'
                 '[faults.stuck]\nstart = 5.0\nduration = 1.0\nentries = [0, 2]\n'
                 '[faults.actuator]\nlimit = [5.0, 2.0]\nrate = 30\n'
                 '[faults.drift]\nparameters = ["f1"]\nfactor = 3.0\nt_start = 1.0\nt_end = 2.0\n')
    f = load_toml(p).faults
    assert f.dropout == Dropout(0.2, ((1.0, 2.0),), "nan")
    assert f.spikes.units == "absolute" and f.stuck.entries == (0, 2) and f.actuator.limit == (5.0, 2.0)
    assert f.actuator.rate == 30.0 and f.drift.parameters == ("f1",) and f.drift.multiplier(1.5) == 2.0
    cfg = load_toml(p)
    assert json.loads(json.dumps(cfg.to_dict()))["faults"]["actuator"]["limit"] == [5.0, 2.0]
    from lbdnn.experiments import from_saved_dict

    assert from_saved_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


BAD_FAULTS = [
    ({"dropout": {"probability": 1.0}}, "faults.dropout.probability"),
    ({"dropout": {"probability": "often"}}, "faults.dropout.probability"),
    ({"dropout": {"mode": "zero"}}, "faults.dropout.mode"),
    ({"dropout": {"intervals": [[2.0, 1.0]]}}, "faults.dropout.intervals[0]"),
    ({"spikes": {"magnitude": -1}}, "faults.spikes.magnitude"),
    ({"spikes": {"units": "sigma"}}, "faults.spikes.units"),
    ({"stuck": {"entries": [7]}}, "faults.stuck.entries[0]"),
    ({"stuck": {"duration": 0}}, "faults.stuck.duration"),
    ({"actuator": {"limit": 0}}, "faults.actuator.limit"),
    ({"actuator": {"rate": [1.0, 2.0, 3.0]}}, "faults.actuator.rate"),
    ({"drift": {"parameters": ["f3"], "factor": 2.0}}, "faults.drift.parameters"),
    ({"drift": {"factor": 2.0}}, "faults.drift.parameters"),
    ({"drift": {"parameters": ["f1"], "t_start": 5.0, "t_end": 1.0}}, "faults.drift.t_end"),
    ({"bogus": {}}, "faults.bogus"),
    ({"dropout": 3}, "faults.dropout"),
]


@pytest.mark.parametrize("data,field", BAD_FAULTS)
def test_bad_fault_settings_name_the_field(data, field):
    with pytest.raises(SettingsError) as info:
        from_dict({"faults": data})
    assert info.value.field == field, str(info.value)


def test_spikes_in_noise_units_need_noise():
    with pytest.raises(SettingsError, match="faults.spikes.units"):
        from_dict({"sim": {"noise": False}, "faults": {"spikes": {"probability": 0.1, "magnitude": 3}}})
    from_dict({"sim": {"noise": False}, "faults": {"spikes": {"probability": 0.1, "magnitude": 3, "units": "absolute"}}})


def test_uuv_drift_names_are_checked():
    from_dict({"faults": {"drift": {"parameters": ["d1"], "factor": 1.5}}}, experiment="uuv")
    with pytest.raises(SettingsError, match="did you mean 'f1'"):
        from_dict({"faults": {"drift": {"parameters": ["f_1"], "factor": 1.5}}})


_LEAF = st.one_of(st.integers(-3, 10), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                  st.text(max_size=4), st.none(), st.lists(st.floats(-2, 5), max_size=3),
                  st.lists(st.lists(st.floats(-1, 5), max_size=3), max_size=2))
_KEYS = ["probability", "intervals", "mode", "magnitude", "units", "start", "duration", "entries", "limit",
         "rate", "parameters", "factor", "t_start", "t_end", "x"]


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(st.sampled_from(["dropout", "spikes", "stuck", "actuator", "drift", "other"]),
                       st.one_of(_LEAF, st.dictionaries(st.sampled_from(_KEYS), _LEAF, max_size=4)), max_size=3))
def test_faults_loader_fuzz_only_raises_settings_errors(data):
    try:
        cfg = from_dict({"faults": data})
    except SettingsError:
        return
    assert isinstance(cfg, ExperimentConfig)


# ----------------------------------------------------------------------------- seeding

def test_fault_stream_is_independent_of_noise_and_shared_by_methods():
    fc = FaultConfig(dropout=Dropout(probability=0.2))
    res, _, cfg, ctx = run("pd", fc)
    ok = ~res.lost
    np.testing.assert_allclose(res.y[ok] - np.hstack((res.x, res.xd))[ok], ctx["noise"][ok], atol=1e-15)
    np.testing.assert_array_equal(ctx["noise"], common.noise_for(cfg_with(None), TwoLinkReference()))
    obs = run("observer", fc)[0]
    np.testing.assert_array_equal(res.faults["dropout"], obs.faults["dropout"])
    other = run("pd", fc, duration=3.0)[0]
    np.testing.assert_array_equal(res.faults["dropout"], other.faults["dropout"])   # reproducible
    s1 = dataclasses.replace(cfg, seed=1)
    res1 = run_method(s1, "pd")[0]
    assert not np.array_equal(res.faults["dropout"], res1.faults["dropout"])


# ----------------------------------------------------------------------------- each fault provokes its effect

def test_random_dropout_rate_and_nan_mode_is_lost_feedback():
    res = run("composite", FaultConfig(dropout=Dropout(probability=0.25)), duration=4.0)[0]
    rate = res.faults["dropout"].mean()
    assert abs(rate - 0.25) < 4 * math.sqrt(0.25 * 0.75 / 400)
    np.testing.assert_array_equal(res.lost, res.faults["dropout"])
    assert np.all(np.isnan(res.y[res.lost])) and np.all(np.isfinite(res.y[~res.lost]))
    nan = run("composite", FaultConfig(dropout=Dropout(probability=0.25, mode="nan")), duration=4.0)[0]
    np.testing.assert_array_equal(res.u, nan.u)
    np.testing.assert_array_equal(res.theta, nan.theta)


def test_scheduled_dropout_intervals():
    res = run("pd", FaultConfig(dropout=Dropout(intervals=((0.5, 1.0), (2.0, 2.25)))))[0]
    expect = ((res.t >= 0.5) & (res.t < 1.0)) | ((res.t >= 2.0) & (res.t < 2.25))
    np.testing.assert_array_equal(res.lost, expect)
    ref = TwoLinkReference()
    k = int(np.argmax(expect))
    xr, vr, ar = ref(res.t[k])
    np.testing.assert_allclose(res.u[k], np.linalg.solve(TwoLink().g(xr, vr), ar))   # SPEC §7 open loop


def test_spikes_at_the_configured_rate_and_size():
    res, _, cfg, ctx = run("pd", FaultConfig(spikes=Spikes(probability=0.05, magnitude=100.0)), duration=4.0)
    dev = res.y - np.hstack((res.x, res.xd)) - ctx["noise"]
    sigma = common.fault_scale(cfg, TwoLinkReference())
    hit = np.abs(dev) > 1e-12
    assert abs(hit.mean() - 0.05) < 4 * math.sqrt(0.05 * 0.95 / hit.size)
    np.testing.assert_allclose(np.abs(dev[hit]), (100.0 * np.broadcast_to(sigma, dev.shape))[hit], rtol=1e-9)
    np.testing.assert_array_equal(res.faults["spike"], hit.any(axis=1))
    absolute = run("pd", FaultConfig(spikes=Spikes(probability=0.05, magnitude=0.2, units="absolute")), duration=4.0)
    dev = absolute[0].y - np.hstack((absolute[0].x, absolute[0].xd)) - absolute[3]["noise"]
    np.testing.assert_allclose(np.abs(dev[np.abs(dev) > 1e-12]), 0.2, rtol=1e-9)


class Spy(PDController):
    """PD that records what it was given."""

    def __init__(self, *a):
        super().__init__(*a)
        self.seen = []

    def step(self, t, measurement):
        self.seen.append(None if measurement is None else np.array(measurement, dtype=float))
        return super().step(t, measurement)


def test_stuck_sensor_the_controller_sees_constant_values():
    cfg = cfg_with(FaultConfig(stuck=StuckSensor(start=1.0, duration=0.5, entries=(1, 3))))
    ctx = prepare(cfg)
    spy = Spy(ctx["plant"], ctx["reference"], 5.0, 5.0)
    res = simulate(ctx["plant"], spy, ctx["reference"], cfg.x0, cfg.xd0, common.sim_options(cfg, ctx["reference"]), noise=ctx["noise"])
    seen = np.array(spy.seen)
    on = (res.t >= 1.0) & (res.t < 1.5)
    np.testing.assert_array_equal(res.faults["stuck"], on)
    frozen = seen[on][:, [1, 3]]
    assert np.all(frozen == frozen[0])
    assert len(np.unique(seen[on][:, 0])) == on.sum()   # the other entries still move
    assert len(np.unique(seen[res.t >= 1.5][:, 1])) == (res.t >= 1.5).sum()   # released
    np.testing.assert_array_equal(seen, res.y)


def test_saturation_bounds_the_applied_input_at_every_sample():
    res = run("composite", FaultConfig(actuator=Actuator(limit=(5.0, 1.0))))[0]
    assert np.all(np.abs(res.u[:, 0]) <= 5.0) and np.all(np.abs(res.u[:, 1]) <= 1.0)
    assert np.abs(res.u_cmd[:, 0]).max() > 5.0
    np.testing.assert_array_equal(res.faults["saturated"], np.any(res.u != res.u_cmd, axis=1))
    free = ~res.faults["saturated"]
    np.testing.assert_array_equal(res.u[free], res.u_cmd[free])


def test_rate_limit_bounds_du_dt():
    rate = 25.0
    res = run("observer", FaultConfig(actuator=Actuator(rate=rate, limit=20.0)))[0]
    du = np.diff(np.vstack((np.zeros(2), res.u)), axis=0) / DT   # the actuator starts at rest
    assert np.all(np.abs(du) <= rate * (1 + 1e-9))
    assert np.all(np.abs(res.u) <= 20.0)
    assert res.faults["rate_limited"].any()


def test_reporting_an_applied_input_equal_to_the_command_changes_nothing():
    """report_applied(u) with u = the command is the paper's setting, bit for bit, for every method."""
    loose = FaultConfig(actuator=Actuator(limit=1e9, report_applied=True))
    for method in ("composite", "tracking", "observer", "pd", "mpc"):
        a = run(method, FaultConfig(actuator=Actuator(limit=1e9)), duration=1.0)[0]
        b = run(method, loose, duration=1.0)[0]
        np.testing.assert_array_equal(a.u, b.u, err_msg=method)


@pytest.mark.parametrize("seed", [0, 1])
def test_anti_windup_under_saturation_and_rate_limit(seed):
    """The applied input reported back: the observer-based and composite controllers stop winding up."""
    for fault in (Actuator(limit=5.0), Actuator(rate=50.0)):
        for method in ("observer", "composite"):
            errs = []
            for report in (False, True):
                cfg = dataclasses.replace(cfg_with(FaultConfig(actuator=dataclasses.replace(fault, report_applied=report)),
                                                   duration=10.0), seed=seed)
                errs.append(run_method(cfg, method, context=prepare(cfg))[1]["e_rms_deg"])
            windup, aw = errs
            assert aw < windup / 5, (fault, method, errs)
            assert aw < 3.0, (fault, method, errs)             # PD, which has no state to wind up: ≈ 4.4°


def test_report_applied_rejects_bad_input():
    from lbdnn.errors import MeasurementError

    cfg = cfg_with()
    ctx = prepare(cfg)
    ctrl = common.build_controller(cfg, "composite", ctx["plant"], ctx["reference"])
    ctrl.step(0.0, np.r_[cfg.x0, cfg.xd0])
    for bad in ([1.0], [np.nan, 0.0], "ab", [[1.0, 2.0]]):
        with pytest.raises(MeasurementError, match="applied input"):
            ctrl.report_applied(bad)
    ctrl.report_applied([0.5, -0.5])                           # fine, and for PD too
    PDController(ctx["plant"], ctx["reference"], 5.0, 5.0).report_applied([0.0, 0.0])


def test_drift_changes_the_plant_friction():
    res = run("pd", FaultConfig(drift=Drift(parameters=("f1", "f2"), factor=2.0, t_start=1.0, t_end=2.0)))[0]
    nominal = TwoLink()
    drifted = TwoLink(TwoLinkParams(f1=10.6, f2=2.2))
    for k in (50, 150, 250):
        x, xd = res.x[k], res.xd[k]
        expect = {50: nominal, 250: drifted}.get(k)
        if expect is None:   # half-way up the ramp
            expect = nominal.with_params(f1=5.3 * 1.5, f2=1.1 * 1.5)
        np.testing.assert_allclose(res.f_true[k], expect.f(x, xd), rtol=1e-12)
    assert res.faults["drift_factor"][0] == 1.0 and res.faults["drift_factor"][-1] == 2.0
    assert not np.allclose(nominal.f(res.x[250], res.xd[250]), res.f_true[250])


def test_with_params_rebuilds_derived_values():
    uuv = UUV()
    heavy = uuv.with_params(m=tuple(2 * v for v in UUVParams().m))
    np.testing.assert_allclose(heavy.g(np.zeros(6), np.zeros(6)), 0.5 * uuv.g(np.zeros(6), np.zeros(6)))
    assert uuv.params == UUVParams()   # the original is unchanged


# ----------------------------------------------------------------------------- divergence

class Blowup(PDController):
    """PD with a fake weight vector that grows without bound (to exercise the θ̂ divergence check)."""

    def reset(self):
        super().reset()
        self.theta = np.ones(3)

    def step(self, t, measurement):
        self.theta = self.theta * 2.0
        return super().step(t, measurement)


def test_theta_divergence_names_time_and_quantity():
    plant, ref = TwoLink(), TwoLinkReference()
    with pytest.raises(DivergenceError) as info:
        simulate(plant, Blowup(plant, ref, 5.0, 5.0), ref, [1.0, -1.0], [0.0, 0.0],
                 SimulationOptions(duration=1.0, divergence_bound=1e3))
    e = info.value
    assert e.quantity == "‖θ̂‖" and math.isclose(e.t, 0.1) and e.value > 1e3
    assert "diverged at t = 0.1 s: ‖θ̂‖ = " in str(e)


def test_fault_driven_divergence_is_marked_not_reported():
    cfg = dataclasses.replace(cfg_with(FaultConfig(actuator=Actuator(limit=1.0)), duration=2.0, divergence_bound=1.5),
                              methods=("pd",))
    summary = run_experiment(cfg, None, progress=False, echo=lambda *a: None)
    m = summary["methods"]["pd"]
    assert m["diverged"] is True and m["e_rms_deg"] is None and "diverged at t = " in m["error"]


def test_wrong_shaped_controller_output_is_an_lbdnn_error():
    class Bad(PDController):
        def step(self, t, measurement):
            return np.zeros(1)

    plant, ref = TwoLink(), TwoLinkReference()
    with pytest.raises(LbdnnError, match=r"returned u of shape \(1,\)"):
        simulate(plant, Bad(plant, ref, 5.0, 5.0), ref, [1.0, -1.0], [0.0, 0.0], SimulationOptions(duration=0.1))


# ----------------------------------------------------------------------------- step() fuzz

_CTRL_CFG = dataclasses.replace(preset("two-link", "paper"), network=dataclasses.replace(
    preset("two-link", "paper").network, hidden_layers=2, neurons=3))
_CTX = prepare(dataclasses.replace(_CTRL_CFG, sim=dataclasses.replace(_CTRL_CFG.sim, duration=0.1)))
CONTROLLERS = ("composite", "tracking", "observer", "pd")


def fresh_controller(method):
    return common.build_controller(_CTRL_CFG, method, _CTX["plant"], _CTX["reference"], network=_CTX["network"],
                                   theta0=_CTX["theta0"])

_num = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e300, -1e300, 1e154, 5e-324]),
                 st.floats(-3, 3))
_meas = st.one_of(
    st.none(),
    st.lists(_num, min_size=4, max_size=4),
    st.lists(st.floats(-2, 2), min_size=4, max_size=4),
    st.lists(_num, max_size=7),
    st.lists(st.lists(st.floats(-1, 1), min_size=2, max_size=2), min_size=2, max_size=2),
    st.lists(st.lists(st.floats(-1, 1), max_size=3), min_size=1, max_size=3),   # ragged
    st.text(max_size=4), st.just({"x": 1}), st.just([1, "a", 2, 3]), st.just(np.zeros((4, 1))),
    st.just([1 + 2j, 0, 0, 0]), st.just(object()),
)
_time = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.none(), st.text(max_size=3),
                  st.sampled_from([1e-300, 5e-324, 1e300, -1e308, 1e308, 10 ** 400, True, np.float32(0.5)]),
                  st.just(np.zeros(2)), st.just([0.1]), st.integers(-5, 5), st.just(1 + 1j))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")   # overflow on 1e300 inputs is expected, then reported
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(CONTROLLERS),
       st.lists(st.tuples(st.one_of(st.none(), _time), _meas), min_size=1, max_size=8))
def test_step_fuzz_only_lbdnn_errors_escape(method, calls):
    """Random shapes, NaN/inf/huge values, non-increasing times, None: nothing but an LbdnnError escapes,
    and a returned u is finite with shape (m,)."""
    ctrl = fresh_controller(method)
    t_auto = 0.0
    for t, meas in calls:
        if t is None:   # a well-formed time most of the time, so the measurement path is exercised
            t_auto += 0.01
            t = t_auto
        try:
            u = ctrl.step(t, meas)
        except LbdnnError:
            continue
        u = np.asarray(u)
        assert u.shape == (2,) and np.all(np.isfinite(u)), (t, meas, u)


def test_step_internal_failure_is_named():
    """A tiny time step between two samples: an error naming the step and the time, never a raw numpy error."""
    ctrl = fresh_controller("composite")
    ctrl.step(0.0, np.zeros(4))
    try:
        ctrl.step(1e-300, np.zeros(4))
    except LbdnnError as exc:
        assert "step 1" in str(exc)


# ----------------------------------------------------------------------------- provenance and data safety

def test_npz_carries_settings_and_version(tmp_path):
    from lbdnn import __version__

    cfg = dataclasses.replace(cfg_with(None, duration=0.5), methods=("pd",), seed=3)
    run_experiment(cfg, tmp_path, progress=False)
    res = SimulationResult.from_npz(tmp_path / "pd.npz")
    assert res.lbdnn_version == __version__
    assert res.settings == json.loads((tmp_path / "metrics.json").read_text())["config"]
    from lbdnn.experiments import from_saved_dict

    assert from_saved_dict(res.settings) == cfg


def test_old_npz_without_metadata_still_loads(tmp_path):
    res = run("pd", FaultConfig(actuator=Actuator(limit=5.0)), duration=0.3)[0]
    old = {"t": res.t, "x": res.x, "xd": res.xd, "x_ref": res.x_ref, "xd_ref": res.xd_ref, "u": res.u,
           "f_true": res.f_true, "lost": res.lost, "final_state": res.final_state, "method": np.array("pd")}
    np.savez_compressed(tmp_path / "old.npz", **old)
    back = SimulationResult.from_npz(tmp_path / "old.npz")
    assert back.metadata == {} and back.lbdnn_version is None and back.faults == {}
    np.testing.assert_array_equal(back.u, res.u)
    res.to_npz(tmp_path / "new.npz")
    new = SimulationResult.from_npz(tmp_path / "new.npz")
    np.testing.assert_array_equal(new.u_cmd, res.u_cmd)
    np.testing.assert_array_equal(new.faults["saturated"], res.faults["saturated"])
    assert "fault_saturated" in new.to_dataframe().columns


def test_interrupted_run_leaves_no_metrics_json(tmp_path, monkeypatch):
    """A run stopped after its logs but before the end leaves no metrics.json (written last) and no temp file."""
    from lbdnn.experiments import runner

    def interrupted(path, text):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "atomic_write_text", interrupted)
    cfg = dataclasses.replace(cfg_with(None, duration=0.3), methods=("pd",))
    with pytest.raises(KeyboardInterrupt):
        run_experiment(cfg, tmp_path, progress=False)
    assert (tmp_path / "pd.npz").is_file() and not (tmp_path / "metrics.json").exists()
    assert not list(tmp_path.glob(".*.tmp"))


def test_killed_faults_run_leaves_no_metrics_json(tmp_path):
    """SIGKILL mid-way through `lbdnn run faults`: no metrics.json (a stale one is removed first); every log left
    behind is complete (atomic writes: only dot-prefixed temp files can be partial)."""
    out = tmp_path / "f"
    out.mkdir()
    (out / "metrics.json").write_text('{"stale": true}')
    exe = Path(sys.executable).with_name("lbdnn")
    proc = subprocess.Popen([str(exe), "run", "faults", "--duration", "2", "--methods", "pd,observer", "--out", str(out),
                             "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300   # a cold cache compiles the kernels first
        while not list(out.glob("*/*.npz")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "the run finished before it could be interrupted"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (out / "metrics.json").exists()
    logs = [p for p in out.rglob("*.npz")]
    assert logs
    for p in logs:
        SimulationResult.from_npz(p)   # complete


def test_faults_cli_small(tmp_path, capsys):
    from lbdnn.cli import main

    out = tmp_path / "f"
    assert main(["run", "faults", "--duration", "1", "--methods", "pd,composite", "--out", str(out),
                 "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["methods"]) == {"none", "dropout", "spikes", "stuck", "saturation", "saturation_aw", "rate_limit",
                                 "rate_limit_aw", "drift"}
    assert m["methods"]["none"]["pd"]["e_rms_deg_ratio"] == 1.0
    assert m["methods"]["saturation"]["composite"]["saturated"] > 0
    table = (out / "table.md").read_text()
    assert "‖e‖ RMS (deg)" in table and "| rate_limit |" in table and table in capsys.readouterr().out
    res = SimulationResult.from_npz(out / "drift" / "pd.npz")
    assert res.metadata["fault_case"] == "drift" and res.settings["faults"]["drift"]["factor"] == 2.0
    assert main(["run", "faults", "--integrator", "euler", "--out", str(out), "--no-progress"]) == 2
    assert "--integrator" in capsys.readouterr().err


def test_drifted_copies_share_one_parametric_trace():
    """Each drifted copy of a traced plant evaluates the run's one graph (parameters as inputs) at its own
    values — its f, g those of its own equations — and the UUV, whose parameters need numbers, drifts
    untraced with the reason kept."""
    from lbdnn.faults import FaultInjector
    from lbdnn.plants.compiled_model import ParametricTrace, drift_trace
    from lbdnn.plants.ops import NUMPY

    plant = TwoLink().compile()
    inj = FaultInjector(FaultConfig(drift=Drift(parameters=("f1", "p3"), factor=2.0, t_start=0.0, t_end=1.0)),
                        plant, 100, 0.01)
    inj.drift_trace, inj.drift_trace_note = drift_trace(plant, ("f1", "p3"))
    assert drift_trace(plant, ("f1", "p3"))[0] is inj.drift_trace      # one graph per plant and parameter set
    rng = np.random.default_rng(1)
    seen = []                                    # the copies themselves: an id() of a freed one can recur
    for k in (10, 11, 50, 99):
        P = inj.plant_at(k, 0.01 * k)
        assert isinstance(P.compiled, ParametricTrace) and P.compiled.trace is inj.drift_trace
        assert P.params.f1 == pytest.approx(5.3 * (1 + 0.01 * k)) and P.params.p3 == pytest.approx(0.242 * (1 + 0.01 * k))
        seen.append(P)
        x, xd = rng.normal(0, 0.5, 2), rng.normal(0, 0.5, 2)
        f0, g0 = P.dynamics(x, xd, NUMPY)
        f1, g1 = P.fg(x, xd)
        np.testing.assert_allclose(f1, f0, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(g1, g0, rtol=1e-12, atol=1e-12)
        X1 = P.compiled.advance(np.r_[x, xd], np.ones(2), 0.0025, 4)
        assert X1.shape == (4,) and np.all(np.isfinite(X1))
    assert len({id(P) for P in seen}) == 4        # a new copy per factor, one graph for all
    uuv = UUV().compile()
    inj_u = FaultInjector(FaultConfig(drift=Drift(parameters=("d1",), factor=1.5, t_start=0.0, t_end=1.0)), uuv,
                          10, 0.01)
    inj_u.drift_trace, inj_u.drift_trace_note = drift_trace(uuv, ("d1",))
    assert inj_u.drift_trace is None and "could not be traced as inputs" in inj_u.drift_trace_note
    assert inj_u.plant_at(5, 0.05).compiled is None
