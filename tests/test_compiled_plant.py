"""Plants compiled from their own ``dynamics`` (lbdnn.plants.compiled_model) against the eager evaluation."""
import copy
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

from lbdnn.errors import SettingsError
from lbdnn.plants import Plant
from lbdnn.plants.ops import NUMPY
from lbdnn.plants.two_link import TwoLink
from lbdnn.plants.uuv import UUV
from lbdnn.simulator import SimulationOptions, _rk4, simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
from duffing_vdp import DuffingVanDerPol  # noqa: E402


def _eager(plant):
    c = copy.copy(plant)   # copies are uncompiled
    assert c.compiled is None
    return c


@pytest.mark.parametrize("make", [TwoLink, UUV, DuffingVanDerPol], ids=["two-link", "uuv", "duffing-vdp"])
def test_compiled_fg_and_advance_equal_the_eager_ones(make):
    plant = make().compile()
    assert plant.compiled is not None, plant.compile_note
    eager = _eager(plant)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, xd, u = rng.normal(0, 0.5, plant.n), rng.normal(0, 0.5, plant.n), rng.normal(0, 5, plant.m)
        f0, g0 = eager.fg(x, xd)
        f1, g1 = plant.fg(x, xd)
        np.testing.assert_allclose(f1, f0, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(g1, g0, rtol=1e-13, atol=1e-13)
        X = np.concatenate((x, xd))
        for steps in (1, 4, 11):
            np.testing.assert_allclose(plant.compiled.advance(X, u, 0.0025, steps), _rk4(eager, X, u, 0.0025, steps),
                                       rtol=1e-12, atol=1e-13)
    f, g = plant.fg(x, xd)
    f[0] = g[0, 0] = 99.0          # the returned arrays are the caller's, not the compiled plant's buffers
    assert plant.fg(x, xd)[0][0] != 99.0 and plant.fg(x, xd)[1][0, 0] != 99.0


class Branchy(Plant):
    """A branch on the state: CasADi cannot trace it, so the plant must run eagerly and say why."""

    n = m = 2

    def dynamics(self, x, xdot, ops=NUMPY):
        k = 1.0 if x[0] > 0 else 2.0
        return ops.vector([-k * x[0], -xdot[1]]), ops.eye(2)


class Impure(Plant):
    """Its numbers change between calls: the compiled trace cannot agree with it, so it stays eager."""

    n = m = 2
    calls = 0

    def dynamics(self, x, xdot, ops=NUMPY):
        Impure.calls += 1
        return ops.vector([-x[0] * Impure.calls, -xdot[1]]), ops.eye(2)


def test_a_plant_that_cannot_be_traced_runs_eagerly_and_says_why():
    plant = Branchy().compile()
    assert plant.compiled is None and "could not be traced" in plant.compile_note
    np.testing.assert_allclose(plant.fg(np.array([-0.5, 0.2]), np.array([0.0, 1.0]))[0], [1.0, -1.0])
    plant = Impure().compile()
    assert plant.compiled is None and "differs from its numpy evaluation" in plant.compile_note


class Stateful(Plant):
    n = m = 2

    def __init__(self, k=1.0):
        self.k = k

    def dynamics(self, x, xdot, ops=NUMPY):
        return ops.vector([-self.k * x[0], -self.k * x[1]]), ops.eye(2)


def test_a_changed_attribute_is_noticed_and_copies_start_uncompiled():
    plant = Stateful().compile()
    assert plant.compiled is not None
    plant.k = 3.0
    plant.compile()                                     # what the simulator and the controllers call
    np.testing.assert_allclose(plant.fg([1.0, 2.0], [0, 0])[0], [-3.0, -6.0])
    assert pickle.loads(pickle.dumps(plant)).compiled is None
    drifted = TwoLink().compile().with_params(f1=10.6)
    assert drifted.compiled is None and drifted.params.f1 == 10.6


def _short_run(engine, **faults):
    from lbdnn.experiments import preset
    from lbdnn.experiments.common import build_controller, sim_options
    from lbdnn.experiments.registry import build_plant, build_reference

    cfg = preset("two-link", "paper")
    plant, ref = build_plant(cfg), build_reference(cfg)
    ctrl = build_controller(cfg, "composite", plant, ref)
    opt = sim_options(cfg, ref)
    from dataclasses import replace

    opt = replace(opt, duration=1.0, engine=engine, feedback=type(opt.feedback)(((0.5, 0.7),)))
    return plant, simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, opt)


def test_reference_engine_gives_the_compiled_numbers_and_leaves_the_plant_compiled():
    plant_c, fast = _short_run("compiled")
    plant_r, ref = _short_run("reference")
    assert plant_c.compiled is not None and plant_r.compiled is not None   # set aside for the run, then back
    for key in ("x", "xd", "u", "f_true", "f_est"):
        np.testing.assert_allclose(getattr(fast, key), getattr(ref, key), rtol=1e-10, atol=1e-12, err_msg=key)
    np.testing.assert_allclose(fast.theta, ref.theta, rtol=1e-10, atol=1e-12)


def test_an_unknown_engine_is_a_settings_error():
    from lbdnn.config import SimConfig

    with pytest.raises(SettingsError, match="engine"):
        SimConfig(engine="gpu").validate()
    from lbdnn.controllers import PDController
    from lbdnn.references import TwoLinkReference

    plant = TwoLink()
    with pytest.raises(SettingsError, match="engine"):
        simulate(plant, PDController(plant, TwoLinkReference(), 5.0, 5.0), TwoLinkReference(), [0, 0], [0, 0],
                 SimulationOptions(duration=0.02, engine="fast"))


@pytest.mark.parametrize("options, field, message", [
    (dict(dt=0.0), "dt", "must be > 0 and finite, got 0.0"),
    (dict(dt=-0.01), "dt", "must be > 0 and finite"),
    (dict(dt=float("nan")), "dt", "must be > 0 and finite, got nan"),
    (dict(duration=float("inf")), "duration", "must be > 0 and finite, got inf"),
    (dict(duration="10"), "duration", "must be a number, got str '10'"),
    (dict(dt=0.3, duration=0.1), "dt", "must not exceed duration = 0.1"),
    (dict(substeps=0), "substeps", "must be an integer ≥ 1, got int 0"),
    (dict(substeps=2.5), "substeps", "must be an integer ≥ 1, got float 2.5"),
    (dict(duration=1e9), "duration", r"100,000,000,000 control periods of one run .* exceed the maximum"),
    (dict(divergence_bound=float("nan")), "divergence_bound", "must be > 0 and not NaN, got nan"),
    (dict(test_every=0.0), "test_every", "must be > 0 and finite"),
    # the feedback schedule, the faults and their seed as a settings file's (they ran silently wrong: a
    # negative actuator limit flipped u's sign, a probability 1.5 dropped every sample, a NaN interval none)
    (dict(feedback=[(0.1, 0.3)]), "feedback", "must be a FeedbackSchedule, got list"),
    (dict(feedback="fb"), "feedback", "must be a FeedbackSchedule, got str"),
    ("fb-nan", r"feedback\.intervals\[0\]", "must satisfy 0 ≤ start < end"),
    ("fb-reversed", r"feedback\.intervals\[0\]", "must satisfy 0 ≤ start < end"),
    ("fb-flat", r"feedback\.intervals\[0\]", r"must be \[start, end\] \(two numbers\), got 0.1"),
    ("limit", r"faults\.actuator\.limit", "must be > 0"),
    ("dropout", r"faults\.dropout\.probability", "must satisfy 0 ≤ p < 1, got 1.5"),
    (dict(faults="none"), "faults", "must be a FaultConfig, got str"),
    (dict(fault_seed="abc"), "fault_seed", r"must be an integer ≥ 0 \(or a SeedSequence\), got str 'abc'"),
    (dict(fault_seed=-1), "fault_seed", r"must be an integer ≥ 0 \(or a SeedSequence\), got int -1"),
    ("limit-list", r"faults\.actuator\.limit", r"must be a number or a tuple of numbers \(one per input\), got list"),
    ("dropout-str", r"faults\.dropout\.probability", "holds a value of the wrong type"),
    ("stuck-str", r"faults\.stuck\.duration", "holds a value of the wrong type"),
    (dict(fault_scale=np.ones(3)), "fault_scale", r"must have shape \(4,\), got \(3,\)"),
    (dict(fault_scale=np.full(4, np.nan)), "fault_scale", "must be finite"),
    (dict(fault_scale=-np.ones(4)), "fault_scale", "must be ≥ 0"),
])
def test_simulation_options_from_python_are_refused_naming_the_field(options, field, message):
    """SimulationOptions built in Python meet the rules of the settings' [sim] table (one function for
    both): a zero period was a ZeroDivisionError, a negative one numpy's "negative dimensions", 1e9 s a
    745 GiB allocation."""
    from lbdnn.controllers import PDController
    from lbdnn.references import TwoLinkReference

    from lbdnn import faults
    from lbdnn.simulator import FeedbackSchedule

    built = {"fb-nan": dict(feedback=FeedbackSchedule(((float("nan"), 0.3),))),
             "fb-reversed": dict(feedback=FeedbackSchedule(((0.3, 0.1),))),
             "fb-flat": dict(feedback=FeedbackSchedule((0.1, 0.3))),
             "limit": dict(faults=faults.FaultConfig(actuator=faults.Actuator(limit=-1.0))),
             "dropout": dict(faults=faults.FaultConfig(dropout=faults.Dropout(probability=1.5))),
             "limit-list": dict(faults=faults.FaultConfig(actuator=faults.Actuator(limit=[1.0, 2.0]))),
             "dropout-str": dict(faults=faults.FaultConfig(dropout=faults.Dropout(probability="0.1"))),
             "stuck-str": dict(faults=faults.FaultConfig(stuck=faults.StuckSensor(start=0.1, duration="2")))}
    options = built[options] if isinstance(options, str) else options
    plant = TwoLink()
    with pytest.raises(SettingsError, match=rf"^SimulationOptions\.{field}: {message}"):
        simulate(plant, PDController(plant, TwoLinkReference(), 5.0, 5.0), TwoLinkReference(), [0, 0], [0, 0],
                 SimulationOptions(**{"duration": 0.5, **options}))


def test_simulate_refuses_options_that_are_not_simulation_options():
    from lbdnn.controllers import PDController
    from lbdnn.references import TwoLinkReference

    plant = TwoLink()
    with pytest.raises(SettingsError, match="^options: must be a SimulationOptions, got dict"):
        simulate(plant, PDController(plant, TwoLinkReference(), 5.0, 5.0), TwoLinkReference(), [0, 0], [0, 0],
                 {"duration": 0.5})


def test_references_trace_and_sample_as_written():
    from duffing_vdp import TwoToneReference

    from lbdnn.references import MultiSineReference, Reference, TwoLinkReference

    times = np.linspace(0.0, 20.0, 301)
    multi = MultiSineReference([0.1, 0.2], [[0.1, 0.2, 0.05], [0.3, 0.1, 0.02]], [[1, 2, 0.7], [3, 4, 1.1]],
                               [[0, 1, 2], [2, 3, 4]])
    for ref in (TwoLinkReference(), TwoToneReference(), multi):
        ref.compile()
        assert ref.compiled is not None, ref.compile_note
        plain = copy.copy(ref)
        assert plain.compiled is None
        for t in (0.0, 0.5, 7.3):
            for a, b in zip(ref.at(t), plain(t)):
                np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
        for a, b in zip(ref.sample(times), plain.sample(times)):
            assert a.shape == (times.size, ref.n)
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)

    class Summed(Reference):      # numpy's reductions over a CasADi matrix do not trace
        n = 2

        def __call__(self, t):
            arg = np.array([[1.0, 2.0], [3.0, 4.0]]) * t
            return np.sin(arg).sum(1), np.cos(arg).sum(1), np.zeros(2)

    summed = Summed().compile()
    # it stays as written, and says so
    assert summed.compiled is None and "could not be traced" in summed.compile_note
    np.testing.assert_allclose(summed.at(0.3)[0], summed(0.3)[0])


def test_a_multisine_reference_runs_in_the_compiled_loop(monkeypatch):
    """The multi-sine reference traces, so a traced plant tracking it takes the compiled loop, with the
    numbers of the Python loop."""
    from lbdnn import loop
    from lbdnn.controllers import PDController
    from lbdnn.references import MultiSineReference

    plant = TwoLink()
    ref = MultiSineReference([0.1, -0.2], [[0.2, 0.05], [0.1, 0.03]], [[0.9, 2.3], [1.4, 3.1]], [[0, 1], [2, 3]])
    runs = {}
    for engine in ("compiled", "reference"):
        opt = SimulationOptions(duration=2.0, engine=engine)
        ctrl = PDController(plant, ref, 5.0, 5.0)
        if engine == "compiled":
            plant.compile()
            ref.compile()
            assert loop.unsupported(plant, ctrl, ref, opt, None, None) == ""
        calls = []
        real_run = loop.run
        monkeypatch.setattr(loop, "run", lambda *a, **k: calls.append(1) or real_run(*a, **k))
        runs[engine] = simulate(plant, ctrl, ref, [0.1, -0.2], [0.0, 0.0], opt)
        assert len(calls) == (engine == "compiled")
    np.testing.assert_allclose(runs["compiled"].x, runs["reference"].x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(runs["compiled"].u, runs["reference"].u, rtol=0, atol=1e-10)


def test_a_reference_changed_after_tracing_is_traced_again():
    from lbdnn.references import TwoLinkReference

    ref = TwoLinkReference().compile()
    ref.amplitude = 0.5
    ref.compile()
    np.testing.assert_allclose(ref.at(1.0)[0], TwoLinkReference(0.5)(1.0)[0], rtol=1e-13)


def test_plants_of_one_graph_share_their_period_tape_and_others_do_not():
    """The RK4 period's tape is made once per plant graph (every run builds its plant anew): two plants with
    the same parameters get the same tape, a changed parameter a new one, and the shared tape is the one a
    fresh build gives."""
    from lbdnn import loop
    from lbdnn.tape import make_tape

    from lbdnn.plants.two_link import TwoLinkParams

    a, b, c = TwoLink().compile(), TwoLink().compile(), TwoLink(TwoLinkParams(f1=2.5)).compile()
    ta, tb, tc = (loop._advance_tape(p.compiled, 4) for p in (a, b, c))
    assert ta is tb and tc is not ta
    fresh = make_tape(b.compiled._build_advance(4))
    for x, y in zip(ta.arrays(), fresh.arrays()):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(tc.c, ta.c)          # f1 enters as a constant
    assert loop._advance_tape(a.compiled, 1) is not ta


def test_reference_sampling_runs_the_tape_or_else_casadi_bit_for_bit():
    import casadi as ca

    from lbdnn.references import Reference, TwoLinkReference
    from lbdnn.tape import Untranslatable, make_tape
    from lbdnn.traced import Buffered

    times = np.linspace(0.0, 30.0, 1001)
    ref = TwoLinkReference().compile()
    want = Buffered(ref.compiled._fn.map(times.size))(times)      # CasADi's own evaluation
    for got, w in zip(ref.sample(times), want):
        np.testing.assert_array_equal(got, w.reshape(times.size, ref.n))

    class ErfReference(Reference):            # erf is an instruction the tape does not run: CasADi evaluates
        n = 1

        def __call__(self, t):
            sym = isinstance(t, ca.SX)
            e = ca.erf(t) if sym else np.array([__import__("math").erf(t)])
            d = 2.0 / np.sqrt(np.pi) * (ca.exp(-t * t) if sym else np.exp(-t * t))
            return e, d, -2.0 * t * d

    erf = ErfReference().compile()
    assert erf.compiled is not None, erf.compile_note
    with pytest.raises(Untranslatable, match="instruction"):
        make_tape(erf.compiled._fn)
    x, v, a = erf.sample(times)
    np.testing.assert_allclose(x[:, 0], [__import__("math").erf(t) for t in times], rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(a[:, 0], -2.0 * times * v[:, 0], rtol=1e-14, atol=1e-300)


@pytest.mark.parametrize("kw, message", [
    (dict(test_points=np.zeros((5, 3))), r"^test_points: must have shape \(N, 4\), got \(5, 3\)"),
    (dict(test_points=np.zeros(4)), r"^test_points: must have shape \(N, 4\), got \(4,\)"),
    (dict(test_points=np.full((5, 4), np.nan)), r"^test_points: must be finite, got nan at index \(0, 0\)"),
    (dict(noise=np.zeros((10, 3))), r"^noise: must have shape \(10, 4\), got \(10, 3\)"),
    (dict(noise=[[0.0, 0.0, 0.0, 0.0]] * 9 + [[0.0]]), r"^noise: must be an array of shape \(10, 4\) of numbers"),
])
def test_simulate_refuses_test_points_and_noise_that_do_not_fit(kw, message):
    """A test set of the wrong width was an MLP ValueError, a 1-d or NaN one accepted; a ragged noise list an
    AttributeError.  (Noise may hold NaN or inf: a sensor reading them, which the controller refuses or drops.)"""
    from lbdnn.experiments import common, preset, registry

    cfg = preset("two-link", "paper")
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    with pytest.raises(SettingsError, match=message):
        simulate(plant, common.build_controller(cfg, "composite", plant, ref), ref, [0.1, 0.0], [0.0, 0.0],
                 SimulationOptions(duration=0.1), **kw)


def test_a_plant_whose_dynamics_return_the_wrong_shapes_is_named():
    from lbdnn.controllers import PDController
    from lbdnn.errors import ControllerError
    from lbdnn.references import TwoLinkReference

    class Three(Plant):
        n = m = 2

        def dynamics(self, x, xdot, ops=NUMPY):
            return np.array([x[0], x[1], x[0]]), np.eye(2)

    p, ref = Three(), TwoLinkReference()
    with pytest.raises(ControllerError, match=r"Three.dynamics returned f of shape \(3,\) and g of shape \(2, 2\); "
                                              r"the plant has n = 2, m = 2"):
        simulate(p, PDController(p, ref, 5.0, 5.0), ref, [0.1, 0.0], [0.0, 0.0], SimulationOptions(duration=0.1))


def test_simulate_refuses_a_log_that_would_not_fit_in_memory(monkeypatch):
    from lbdnn.controllers import PDController
    from lbdnn.references import TwoLinkReference

    monkeypatch.setenv("LBDNN_MEMORY_LIMIT", "100M")
    plant, ref = TwoLink(), TwoLinkReference()
    with pytest.raises(SettingsError, match=r"^SimulationOptions.duration: the run needs about 1.34 GiB of memory "
                                            r"\(mostly the log: 5,000,000 steps × 36 values\), more than the 100 MiB"):
        simulate(plant, PDController(plant, ref, 5.0, 5.0), ref, [0.1, 0.0], [0.0, 0.0],
                 SimulationOptions(duration=50_000.0))


def test_simulate_refuses_a_reference_of_another_n_strings_and_complex_noise():
    """A six-dimensional reference against a two-link plant ran and logged x_ref of shape (N, 6); string
    initial states and complex noise gave numpy's errors or a ComplexWarning."""
    from lbdnn.controllers import PDController
    from lbdnn.references import HelixReference, TwoLinkReference

    plant, ref = TwoLink(), TwoLinkReference()
    pd = PDController(plant, ref, 5.0, 5.0)
    opt = SimulationOptions(duration=0.5)
    for args, kw, field, message in (
            ((HelixReference(), [1, -1], [0, 0]), {}, "reference", "has n = 6 but the plant has n = 2"),
            ((ref, ["a", "b"], [0, 0]), {}, "x0", "must be numbers"),
            ((ref, [1, -1], [0, 0]), dict(noise=np.zeros((50, 4), complex)), "noise", "must be real numbers")):
        with pytest.raises(SettingsError, match=rf"^{field}: .*{message}"):
            simulate(plant, pd, args[0], args[1], args[2], opt, **kw)


def test_an_integrator_returning_another_shape_is_named():
    from lbdnn.controllers import PDController
    from lbdnn.references import TwoLinkReference

    class Bad:
        def advance(self, plant, X, u, dt, fg):
            return np.zeros(3)

        def reset(self):
            pass

    plant, ref = TwoLink(), TwoLinkReference()
    with pytest.raises(SettingsError, match=r"^integrator: Bad\.advance returned \(3,\), not the state"):
        simulate(plant, PDController(plant, ref, 5.0, 5.0), ref, [1, -1], [0, 0],
                 SimulationOptions(duration=0.5, integrator=Bad()))
