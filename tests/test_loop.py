"""The compiled closed loop (lbdnn.loop) against the Python loop of simulate(): the same numbers, bit for
bit, for every law, network, plant and feature it runs; the same errors; and the cases it leaves to
Python, each named."""
import dataclasses

import numpy as np
import pytest

import lbdnn.loop as loop
from lbdnn.errors import DivergenceError, MeasurementError
from lbdnn.experiments import common, preset, registry
from lbdnn.faults import Actuator, Drift, Dropout, FaultConfig, FaultInjector, Spikes, StuckSensor
from lbdnn.plants.compiled_model import drift_trace
from lbdnn.simulator import simulate
from lbdnn.tape import make_tape, run_tape
from lbdnn.traced import Buffered


def _setup(experiment="two-link", method="composite", duration=3.0, preset_name="paper", **changes):
    cfg = preset(experiment, preset_name)
    sim = dataclasses.replace(cfg.sim, duration=duration, **changes.pop("sim", {}))
    gains = dataclasses.replace(cfg.gains, **changes.pop("gains", {}))
    network = dataclasses.replace(cfg.network, **changes.pop("network", {}))
    return dataclasses.replace(cfg, sim=sim, gains=gains, network=network, methods=(method,), **changes)


def _simulate(cfg, method, compiled: bool, noise=None, test_points=True, nan_is_lost=False,
              compiled_step=True):
    loop.ENABLED = compiled
    try:
        ref = registry.build_reference(cfg)
        plant = registry.build_plant(cfg)
        kw = {}
        if method in ("composite", "tracking"):
            net = common.build_network(cfg)
            kw = dict(network=net, theta0=common.initial_weights(cfg, net))
        ctrl = common.build_controller(cfg, method, plant, ref, **kw)
        ctrl.nan_is_lost = nan_is_lost
        ctrl.compiled_step = compiled_step
        opt = common.sim_options(cfg, ref)
        steps = int(round(opt.duration / opt.dt))
        inj = FaultInjector(opt.faults, plant, steps, opt.dt, seed=opt.fault_seed, scale=opt.fault_scale) \
            if opt.faults.active else None
        if inj is not None and opt.faults.drift.active:       # as simulate() gives its injector
            inj.drift_trace, inj.drift_trace_note = drift_trace(plant.compile(), opt.faults.drift.parameters)
        why = loop.unsupported(plant, ctrl, ref, opt, inj, None)
        res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, opt,
                       noise=common.noise_for(cfg, ref) if noise is None else noise,
                       test_points=common.test_set(cfg, ref) if test_points and method in ("composite", "tracking")
                       else None)
        return res, ctrl, why
    finally:
        loop.ENABLED = True


def _same(a, b):
    for field in ("t", "x", "xd", "x_ref", "xd_ref", "u", "f_true", "f_est", "lost", "test_t", "test_err",
                  "final_state", "theta", "u_cmd", "y"):
        va, vb = getattr(a, field), getattr(b, field)
        if va is None or vb is None:
            assert va is None and vb is None, field
        else:
            np.testing.assert_array_equal(va, vb, err_msg=field)
    assert list(a.faults) == list(b.faults)
    for key in a.faults:
        np.testing.assert_array_equal(a.faults[key], b.faults[key], err_msg=key)
    assert list(a.diagnostics) == list(b.diagnostics)
    for key in a.diagnostics:
        np.testing.assert_array_equal(a.diagnostics[key], b.diagnostics[key], err_msg=key)


CASES = [
    ("two-link", "composite", {}),
    ("two-link", "composite", {"gains": {"adaptation_step": "euler", "observer_timing": "previous-sample"}}),
    ("two-link", "composite", {"network": {"architecture": "resnet"}}),
    ("two-link", "tracking", {}),
    ("two-link", "observer", {"gains": {"observer_timing": "previous-sample"}}),
    ("two-link", "pd", {}),
    ("two-link", "composite", {"sim": {"feedback_loss": ((0.7, 1.3), (2.2, 2.4))}}),
    ("two-link", "tracking", {"sim": {"feedback_loss": ((0.7, 1.3),), "substeps": 10}}),
    ("uuv", "composite", {"sim": {"feedback_loss": ((1.0, 1.5),)}}),
    ("uuv", "observer", {"sim": {"feedback_loss": ()}}),
    # every fault but drift, in the compiled loop too: dropouts (lost and NaN), spikes, a stuck sensor, the
    # actuator's saturation and rate limit, with and without anti-windup
    ("two-link", "composite", {"faults": FaultConfig(
        dropout=Dropout(probability=0.05, intervals=((1.0, 1.2),), mode="nan"),
        spikes=Spikes(probability=0.01, magnitude=0.2, units="absolute"),
        stuck=StuckSensor(start=1.5, duration=0.4, entries=(0, 3)),
        actuator=Actuator(limit=(20.0, 8.0), rate=400.0, report_applied=True))}),
    ("two-link", "tracking", {"faults": FaultConfig(dropout=Dropout(probability=0.1),
                                                    actuator=Actuator(limit=10.0))}),
    ("two-link", "observer", {"faults": FaultConfig(spikes=Spikes(probability=0.02, magnitude=3.0),
                                                    actuator=Actuator(rate=200.0, report_applied=True))}),
    ("two-link", "pd", {"faults": FaultConfig(stuck=StuckSensor(start=0.5, duration=1.0),
                                              actuator=Actuator(limit=5.0, report_applied=True))}),
    # plant drift: the drifting plant's graph with its parameters as inputs, in both loops (a vector of
    # changes during the ramp, then held); with feedback loss and the test-set error on the drifted plant
    ("two-link", "composite", {"sim": {"feedback_loss": ((1.1, 1.4),)}, "faults": FaultConfig(
        drift=Drift(parameters=("f1", "p2"), factor=1.6, t_start=0.5, t_end=1.7))}),
    ("two-link", "pd", {"faults": FaultConfig(drift=Drift(parameters=("p1", "p3"), factor=0.7, t_start=0.0,
                                                          t_end=2.0), actuator=Actuator(limit=30.0))}),
    ("uuv", "composite", {"sim": {"feedback_loss": ((2.0, 2.3),)}, "faults": FaultConfig(spikes=Spikes(probability=0.01, magnitude=2.0),
                                                stuck=StuckSensor(start=1.0, duration=0.5, entries=(2,)),
                                                actuator=Actuator(limit=50.0, rate=1000.0, report_applied=True))}),
]


@pytest.mark.parametrize("experiment,method,changes", CASES)
def test_the_compiled_loop_is_the_python_loop_bit_for_bit(experiment, method, changes):
    cfg = _setup(experiment, method, **changes)
    (fast, ctrl_f, why), (slow, ctrl_s, _) = (_simulate(cfg, method, True), _simulate(cfg, method, False))
    assert why == "", why
    _same(fast, slow)
    # step() through the controllers' Python methods (compiled_step = False): the same numbers again
    methods, ctrl_m, _ = _simulate(cfg, method, False, compiled_step=False)
    assert ctrl_m._ctl is None or ctrl_m._ctl[1] is None
    _same(fast, methods)
    # the controller is left as the Python loop leaves it: the next steps agree too
    assert ctrl_f._k == ctrl_s._k and ctrl_f._t_prev == ctrl_s._t_prev and ctrl_f._pending == ctrl_s._pending
    meas = np.concatenate((fast.final_state[:cfg.n], fast.final_state[cfg.n:]))
    t_next = fast.t[-1] + 2 * cfg.sim.dt
    np.testing.assert_array_equal(ctrl_f.step(t_next, meas), ctrl_s.step(t_next, meas))


def test_a_non_finite_measurement_raises_what_the_python_loop_raises():
    cfg = _setup(duration=0.5)
    ref = registry.build_reference(cfg)
    noise = common.noise_for(cfg, ref).copy()
    noise[17, 1] = np.nan
    messages = []
    for compiled in (True, False):
        with pytest.raises(MeasurementError) as info:
            _simulate(cfg, "composite", compiled, noise=noise)
        messages.append(str(info.value))
    assert messages[0] == messages[1] and "step 17" in messages[0]


def test_nan_measurements_that_stand_for_lost_feedback_are_lost_in_both_loops():
    cfg = _setup(duration=1.0)
    ref = registry.build_reference(cfg)
    noise = common.noise_for(cfg, ref).copy()
    noise[40:55, :] = np.nan                         # all NaN: lost feedback
    noise[70, 1] = np.nan                            # one NaN entry: lost too (no inf among them)
    (fast, _, why), (slow, _, _) = (_simulate(cfg, "composite", c, noise=noise, nan_is_lost=True) for c in (True, False))
    assert why == ""
    _same(fast, slow)
    noise[90, 0] = np.inf                            # an inf is an error, not a loss
    messages = []
    for compiled in (True, False):
        with pytest.raises(MeasurementError) as info:
            _simulate(cfg, "composite", compiled, noise=noise, nan_is_lost=True)
        messages.append(str(info.value))
    assert messages[0] == messages[1] and "step 90" in messages[0]


def test_a_divergence_raises_what_the_python_loop_raises():
    cfg = _setup(duration=0.5, sim={"divergence_bound": 1.0})
    messages = []
    for compiled in (True, False):
        with pytest.raises(DivergenceError) as info:
            _simulate(cfg, "tracking", compiled)
        messages.append(str(info.value))
    assert messages[0] == messages[1]


def test_what_the_loop_leaves_to_python_is_named():
    cfg = _setup(duration=0.2)
    ref = registry.build_reference(cfg)
    plant = registry.build_plant(cfg)
    net = common.build_network(cfg)
    ctrl = common.build_controller(cfg, "composite", plant, ref, network=net, theta0=common.initial_weights(cfg, net))
    opt = common.sim_options(cfg, ref)
    assert loop.unsupported(plant, ctrl, ref, opt, None, None) == ""
    assert "reference engine" in loop.unsupported(plant, ctrl, ref, dataclasses.replace(opt, engine="reference"),
                                                  None, None)
    drift = FaultConfig(drift=Drift(parameters=("p1",), factor=2.0, t_start=0.05, t_end=0.1))
    inj = FaultInjector(drift, plant, 80, opt.dt)
    assert "drift" in loop.unsupported(plant, ctrl, ref, opt, inj, None)     # no trace given: the Python loop
    inj.drift_trace, inj.drift_trace_note = drift_trace(plant, ("p1",))
    assert loop.unsupported(plant, ctrl, ref, opt, inj, None) == ""
    opaque = registry.build_plant(cfg).compile()     # a plant whose parameters take numbers only
    opaque.with_params = lambda **changes: (_ for _ in ()).throw(TypeError("numbers only"))
    inj = FaultInjector(drift, opaque, 80, opt.dt)
    inj.drift_trace, inj.drift_trace_note = drift_trace(opaque, ("p1",))
    why = loop.unsupported(opaque, ctrl, ref, opt, inj, None)
    assert "drifts" in why and "could not be traced as inputs: TypeError: numbers only" in why, why
    assert "integrator" in loop.unsupported(plant, ctrl, ref, dataclasses.replace(opt, integrator="euler"), None,
                                            None)
    ctrl.adaptation.update = lambda *a: None        # a user's own code on the instance must run
    assert "CompositeAdaptation.update is replaced" in loop.unsupported(plant, ctrl, ref, opt, None, None)


@pytest.mark.parametrize("experiment", ["two-link", "uuv"])
def test_a_tape_is_casadis_evaluation_bit_for_bit(experiment):
    cfg = _setup(experiment, duration=0.1, sim={"feedback_loss": ()})
    plant = registry.build_plant(cfg).compile()
    ref = registry.build_reference(cfg).compile()
    rng = np.random.default_rng(0)
    for fn, args in ((plant.compiled._fg_fn, lambda: (rng.normal(0, 0.5, plant.n), rng.normal(0, 0.5, plant.n))),
                     (plant.compiled._build_advance(4),
                      lambda: (rng.normal(0, 0.5, 2 * plant.n), rng.normal(0, 1, plant.m), np.array([2.5e-3]))),
                     (ref.compiled._fn, lambda: (np.array([rng.uniform(0, 100)]),))):
        tape, vm = make_tape(fn), Buffered(fn)
        w = np.zeros(max(1, tape.work))
        for _ in range(5):
            a = args()
            want = np.concatenate([r.copy() for r in vm(*a)])
            got = np.empty(want.size)
            assert run_tape(*tape.arrays(), w, np.concatenate(a), got) == -1
            np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("method", ["composite", "tracking", "observer"])
def test_the_compiled_step_follows_what_changes_between_samples(method):
    """step() as one compiled call against the Python methods, step by step, while a gain changes, θ̂ is
    rebound, the network is swapped for a copy, feedback is lost and the controller is reset: the same
    inputs, bit for bit (the compiled call's cached arguments must follow every one of these)."""
    import copy

    cfg = _setup(method=method, duration=0.5)
    res, _, _ = _simulate(cfg, method, False)
    Y = np.hstack([res.x, res.xd])
    ref, plant = registry.build_reference(cfg), registry.build_plant(cfg)
    kw = {}
    if method != "observer":
        net = common.build_network(cfg)
        kw = dict(network=net, theta0=common.initial_weights(cfg, net))
    ctrls = [common.build_controller(cfg, method, plant, ref, **kw) for _ in range(2)]
    ctrls[1].compiled_step = False
    for k in range(Y.shape[0]):
        if k == 20:
            ctrls = [copy.deepcopy(c) for c in ctrls]     # a copy's counters are its own (bound again)
            for c in ctrls:
                c.plant.compile(), c.reference.compile()     # a copy is untraced
        for c in ctrls:
            if k == 10:
                c.k_r = 7.0
            if k == 12:                                             # a gain of each object the step reads
                if c.observer is not None:
                    c.observer.k_f *= 0.8
                if method == "composite":
                    c.adaptation.alpha3 *= 0.5
                    c.adaptation.gain.beta0 *= 0.5
                    c.adaptation.projection.theta_bar *= 2.0
                elif method == "tracking":
                    c.adaptation.gamma0 *= 0.5
            if k == 15 and method != "observer":
                c.adaptation.theta = c.adaptation.theta * 0.5          # rebound, not written in place
            if k == 18 and method != "observer":
                c.network = copy.deepcopy(c.network)
            if k == 30:
                c.reset()
        meas = [None if 22 <= k < 26 else Y[k]] * 2
        us = [c.step(res.t[k], m) for c, m in zip(ctrls, meas)]
        np.testing.assert_array_equal(us[0], us[1], err_msg=f"step {k}")
    assert ctrls[0]._ctl[1] is not None, ctrls[0].kernel_reason()
    if method != "observer":
        np.testing.assert_array_equal(ctrls[0].theta, ctrls[1].theta)
        a, b = (c.adaptation.projection.active_steps for c in ctrls)
        assert a == b
    mons = [getattr(c, "excitation", None) for c in ctrls]
    if mons[0] is not None:                            # the counters the compiled sample writes in place
        assert (mons[0].windows, mons[0]._rows, mons[0]._elapsed) == (mons[1].windows, mons[1]._rows,
                                                                        mons[1]._elapsed)
        assert mons[0]._rows > 0


def test_the_compiled_step_grows_the_window_buffer_when_the_period_shrinks():
    """step() with a period 20 times shorter than the one the excitation window's row buffer was sized for:
    the buffer grows (no 'buffer is full'), and the compiled and the Python-method steps agree bit for bit,
    window counts and the closed window's values included."""
    cfg = _setup(method="composite", duration=0.5)
    ref, plant = registry.build_reference(cfg), registry.build_plant(cfg)
    net = common.build_network(cfg)
    ctrls = [common.build_controller(cfg, "composite", plant, ref, network=net, theta0=common.initial_weights(cfg, net))
             for _ in range(2)]
    ctrls[1].compiled_step = False
    t, rng = 0.0, np.random.default_rng(3)
    for k in range(2600):
        t += 0.01 if k < 50 else 0.0005
        y = np.concatenate([ref.at(t)[0], ref.at(t)[1]]) + 0.01 * rng.standard_normal(4)
        us = [c.step(t, y) for c in ctrls]
        np.testing.assert_array_equal(us[0], us[1], err_msg=f"step {k}")
    mons = [c.excitation for c in ctrls]
    assert mons[0].windows == mons[1].windows >= 1 and mons[0]._rows == mons[1]._rows
    assert mons[0]._Z.shape[0] > 2 * int(1.25 / 0.01 + 2)          # grew past its first size
    for m in mons:
        m._publish(wait=True)                   # the diagnostics thread's last window, on both
    np.testing.assert_equal(mons[0].values(), mons[1].values())


def test_a_write_of_a_watched_attribute_is_counted_and_a_read_is_not():
    """The compiled step re-reads its gains and checks its cached arguments only after a write that
    lbdnn.watch counted: every gain and every object those arguments come from must count."""
    from lbdnn import watch

    cfg = _setup(method="composite", duration=0.1)
    ctrl = common.build_controller(cfg, "composite", registry.build_plant(cfg), registry.build_reference(cfg),
                                   network=(net := common.build_network(cfg)), theta0=common.initial_weights(cfg, net))
    ad, obs = ctrl.adaptation, ctrl.observer
    owners = [(ctrl, ("plant", "reference", "alpha1", "k_r", "observer", "network", "adaptation", "excitation")),
              (obs, ("alpha1", "alpha2", "k_f", "r_hat")),
              (ad, ("alpha3", "k_theta", "projection", "theta", "gain")),
              (ad.projection, ("theta_bar", "radius", "_den")),
              (ad.gain, ("beta0", "kappa0", "lambda_min", "lambda_max", "_G", "_Kt"))]
    for obj, names in owners:
        for name in names:
            before = watch.writes[0]
            value = getattr(obj, name)
            assert watch.writes[0] == before, f"reading {type(obj).__name__}.{name} counted"
            setattr(obj, name, value)
            assert watch.writes[0] == before + 1, f"{type(obj).__name__}.{name} is not watched"
    before = watch.writes[0]
    ctrl.plant.compile()                     # unchanged: the same trace, nothing to count
    ctrl.plant.__dict__.pop("_compile_fp")
    ctrl.plant.compile()                     # traced again: a new trace the cached arguments must not keep
    assert watch.writes[0] > before


def test_the_step_record_holds_the_compiled_samples_arguments_in_order():
    """step() passes SampleArgs; its fields must be controller_sample's arguments, in order, the same memory."""
    from lbdnn.controllers import sample as ks
    from lbdnn.jit import record_fields

    cfg = _setup(duration=0.1, sim={"feedback_loss": ()})
    _, ctrl, _ = _simulate(cfg, "composite", True, test_points=False)
    args = ctrl._kernel_args()
    back = record_fields(ks.sample_args(args))
    assert len(back) == len(args) == len(ks.SAMPLE_ARGS)

    def same(a, b, name):
        if isinstance(a, np.ndarray):
            assert np.shares_memory(a, b) and (a.shape, a.dtype) == (b.shape, b.dtype), name
        elif isinstance(a, tuple):
            assert len(a) == len(b), name
            for x, z in zip(a, b):
                same(x, z, name)
        else:
            assert a == b, name

    for name, a, b in zip(ks.SAMPLE_ARGS, args, back):
        same(a, b, name)


def test_the_loop_s_window_buffer_is_bounded_by_the_run_not_by_a_window_at_a_tiny_period():
    """At Δt = 1e-7 s a 1 s excitation window would hold 12.5 million samples: the compiled loop's row buffer
    (the monitor's ``room``, asked for what the run has left) holds the run's 1,000 instead — it asked numpy
    for 29 GiB before — and the loop runs."""
    cfg = _setup(duration=1e-4, sim={"dt": 1e-7}, gains={"beta0": 1.0})
    ref, plant = registry.build_reference(cfg), registry.build_plant(cfg)
    ctrl = common.build_controller(cfg, "composite", plant, ref)
    assert loop.unsupported(plant, ctrl, ref, common.sim_options(cfg, ref), None, None) == ""
    res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, common.sim_options(cfg, ref))
    steps = res.t.size
    assert steps == 1000 and np.all(np.isfinite(res.x))
    mon = ctrl.excitation
    assert mon._Z.shape[0] <= plant.n * max(16, steps)
