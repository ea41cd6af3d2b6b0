"""Controllers in a hand-written loop, the observer, lost feedback, bad measurements, determinism."""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from lbdnn.experiments import preset
from lbdnn.controllers import PDController, ObserverBasedController
from lbdnn.errors import MeasurementError, SingularInputMatrixError
from lbdnn.experiments import common
from lbdnn.experiments.runner import prepare, run_method
from lbdnn.plants import TwoLink
from lbdnn.references import TwoLinkReference
from lbdnn.simulator import SimulationOptions, simulate


def short_cfg(**sim):
    cfg = preset("two-link", "paper")
    return dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, duration=3.0, **sim))


def rk4_step(plant, X, u, dt, sub=4):
    h = dt / sub
    n = plant.n

    def d(Z):
        return np.concatenate((Z[n:], plant.accel(Z[:n], Z[n:], u)))

    for _ in range(sub):
        k1 = d(X); k2 = d(X + h / 2 * k1); k3 = d(X + h / 2 * k2); k4 = d(X + h * k3)
        X = X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return X


@pytest.mark.parametrize("method", ["composite", "tracking", "observer", "pd"])
def test_hand_written_loop_equals_simulator(method):
    cfg = short_cfg(noise=False)
    ctx = prepare(cfg)
    plant, ref = ctx["plant"], ctx["reference"]
    ctrl = common.build_controller(cfg, method, plant, ref, network=ctx["network"], theta0=ctx["theta0"])
    res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, common.sim_options(cfg, ref))
    ctrl2 = common.build_controller(cfg, method, plant, ref, network=common.build_network(cfg), theta0=ctx["theta0"])
    X = np.array(cfg.x0 + cfg.xd0, dtype=float)
    us = []
    for k in range(len(res.t)):
        u = ctrl2.step(k * cfg.sim.dt, X)
        us.append(u)
        X = rk4_step(plant, X, u, cfg.sim.dt)
    np.testing.assert_allclose(np.array(us), res.u, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(X, res.final_state, rtol=1e-12, atol=1e-12)


def test_identical_seeds_identical_results():
    cfg = short_cfg()
    a = run_method(cfg, "composite")[0]
    b = run_method(cfg, "composite")[0]
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.theta, b.theta)
    c = run_method(dataclasses.replace(cfg, seed=1), "composite")[0]
    assert not np.array_equal(a.u, c.u)


def test_observer_converges_to_f():
    """On a known plant under PD control, without noise, f̂ tracks f(x, ẋ) closely after the transient."""
    plant, ref = TwoLink(), TwoLinkReference()
    obs_ctrl = ObserverBasedController(plant, ref, alpha1=5.0, k_r=5.0, alpha2=10.0, k_f=10.0)
    res = simulate(plant, obs_ctrl, ref, [0.3, -0.2], [0.0, 0.0], SimulationOptions(duration=20.0))
    late = res.t > 10
    err = np.linalg.norm(res.f_true[late] - res.f_est[late], axis=1)
    scale = np.linalg.norm(res.f_true[late], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.35 * np.sqrt(np.mean(scale ** 2))
    # a faster observer is more accurate: it converges to f as k_f grows
    fast = ObserverBasedController(plant, ref, alpha1=5.0, k_r=5.0, alpha2=40.0, k_f=40.0)
    res2 = simulate(plant, fast, ref, [0.3, -0.2], [0.0, 0.0], SimulationOptions(duration=20.0))
    err2 = np.linalg.norm(res2.f_true[late] - res2.f_est[late], axis=1)
    assert np.sqrt(np.mean(err2 ** 2)) < 0.5 * np.sqrt(np.mean(err ** 2))


def test_lost_feedback_freezes_states_and_uses_open_loop_law():
    cfg = short_cfg(noise=False)
    ctx = prepare(cfg)
    plant, ref = ctx["plant"], ctx["reference"]
    ctrl = common.build_controller(cfg, "composite", plant, ref, network=ctx["network"], theta0=ctx["theta0"])
    X = np.array(cfg.x0 + cfg.xd0)
    for k in range(50):
        ctrl.step(k * 0.01, X)
    before = ctrl.theta.copy()
    ctrl.step(0.50, None)          # the outage begins: sample 49's update is applied first, θ̂(t_loss)
    assert not np.array_equal(before, ctrl.theta)
    theta, G = ctrl.theta.copy(), ctrl.adaptation.gain.Gamma.copy()
    obs = ctrl.observer.state()
    for k in range(51, 80):
        u = ctrl.step(k * 0.01, None)
        xr, vr, ar = ref(k * 0.01)
        phi = ctrl.network.forward(np.concatenate((xr, vr)), theta)
        np.testing.assert_allclose(u, np.linalg.solve(plant.g(xr, vr), ar - phi))
    np.testing.assert_array_equal(theta, ctrl.theta)
    np.testing.assert_array_equal(G, ctrl.adaptation.gain.Gamma)
    for key, val in obs.items():
        np.testing.assert_array_equal(val, ctrl.observer.state()[key])
    ctrl.step(0.80, X)             # feedback returns: resumes from the frozen state, no catch-up step
    np.testing.assert_array_equal(theta, ctrl.theta)
    ctrl.step(0.81, X)
    assert not np.array_equal(theta, ctrl.theta)


def test_nan_measurement_is_lost_feedback_only_when_configured():
    plant, ref = TwoLink(), TwoLinkReference()
    pd = PDController(plant, ref, 5.0, 5.0)
    with pytest.raises(MeasurementError, match=r"step 0 \(t = 0\): measurement entries \[1\] are not finite"):
        pd.step(0.0, [0.1, np.nan, 0.0, 0.0])
    pd.nan_is_lost = True
    u = pd.step(0.0, [0.1, np.nan, 0.0, 0.0])
    xr, vr, ar = ref(0.0)
    np.testing.assert_allclose(u, np.linalg.solve(plant.g(xr, vr), ar))
    with pytest.raises(MeasurementError, match="not finite"):
        pd.step(0.01, [0.1, np.inf, 0.0, 0.0])


def test_bad_measurements_and_times_are_named():
    pd = PDController(TwoLink(), TwoLinkReference(), 5.0, 5.0)
    with pytest.raises(MeasurementError, match=r"shape \(4,\)"):
        pd.step(0.0, [0.0, 0.0])
    pd.step(0.0, np.zeros(4))
    with pytest.raises(MeasurementError, match="time must increase"):
        pd.step(0.0, np.zeros(4))


def test_singular_g_is_reported_with_time_and_condition_number():
    class Degenerate(TwoLink):
        def dynamics(self, x, xdot, ops=None):
            f, g = super().dynamics(x, xdot)
            return f, np.array([[1.0, 1.0], [1.0, 1.0]])

    pd = PDController(Degenerate(), TwoLinkReference(), 5.0, 5.0)
    with pytest.raises(SingularInputMatrixError, match=r"t = 0 s: input matrix g is singular"):
        pd.step(0.0, np.ones(4))


def test_ten_by_ten_network_is_stable_at_paper_gains():
    """SPEC §3's pitfall: the 10×10 network with α3 = 20 must not blow up at t = 0."""
    cfg = short_cfg()
    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, hidden_layers=10, neurons=10),
                              sim=dataclasses.replace(cfg.sim, duration=2.0))
    res, met = run_method(cfg, "composite")
    assert not met["diverged"]
    assert np.all(np.isfinite(res.theta))
    assert np.linalg.norm(res.e[-50:], axis=1).max() < 0.05


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 6), extra=st.integers(0, 3))
def test_g_pinv_kernel_equals_the_pseudo_inverse(seed, n, extra):
    """g⁺ v of the kernel (LU with pivoting) against numpy's SVD pseudo-inverse, square and wide g."""
    from lbdnn.controllers.base import apply_g_pinv

    rng = np.random.default_rng(seed)
    g = rng.normal(size=(n, n + extra)) + 3 * np.eye(n, n + extra)
    v = rng.normal(size=n)
    np.testing.assert_allclose(apply_g_pinv(g, v, 0.0), np.linalg.pinv(g) @ v, rtol=1e-9, atol=1e-12)


def test_g_pinv_refuses_bad_shapes_and_values():
    from lbdnn.controllers.base import apply_g_pinv
    from lbdnn.errors import ControllerError

    with pytest.raises(ControllerError, match="shape"):
        apply_g_pinv(np.eye(2), np.ones(3), 0.1)
    with pytest.raises(ControllerError, match="not finite"):
        apply_g_pinv(np.array([[1.0, np.nan], [0.0, 1.0]]), np.ones(2), 0.2)
    with pytest.raises(SingularInputMatrixError, match="t = 0.3 s"):
        apply_g_pinv(np.zeros((2, 2)), np.ones(2), 0.3)
    with pytest.raises(SingularInputMatrixError):
        apply_g_pinv(np.array([[1.0, 0.0], [0.0, 1e-14]]), np.ones(2), 0.4)


def test_a_reference_or_g_of_the_wrong_shape_is_named_not_read_out_of_bounds():
    """The control-law kernels do not check indices: shapes are checked before them."""
    from lbdnn.errors import ControllerError
    from lbdnn.references import Reference

    class Short(Reference):
        n = 2

        def __call__(self, t):
            return np.zeros(1), np.zeros(1), np.zeros(1)

    class WideG(TwoLink):
        def fg(self, x, xdot):
            return np.zeros(2), np.eye(3)

    with pytest.raises(ControllerError, match=r"x_d must have shape \(2,\), got \(1,\)"):
        PDController(TwoLink(), Short(), 5.0, 5.0).step(0.0, np.zeros(4))
    with pytest.raises(ControllerError, match=r"g must have shape \(2, 2\), got \(3, 3\)"):
        PDController(WideG(), TwoLinkReference(), 5.0, 5.0).step(0.0, np.zeros(4))


@pytest.mark.parametrize("method", ["composite", "tracking", "observer", "pd"])
def test_steps_short_path_is_controller_step_bit_for_bit_and_refuses_the_same(method):
    """step()'s short path (a float time, a float64 vector: the measurement checked in the kernel) gives what
    Controller.step's full checks give, bit for bit, and a measurement or time they refuse it refuses with
    the same message, changing nothing; with nan_is_lost a NaN sample is lost feedback on both."""
    from lbdnn.controllers.base import Controller
    from lbdnn.experiments import registry

    cfg = short_cfg()
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    a, b = (common.build_controller(cfg, method, plant, ref) for _ in range(2))
    rng = np.random.default_rng(1)
    X = np.array([0.2, -0.1, 0.0, 0.1])
    for k in range(120):
        t = 0.01 * k
        y = X + rng.normal(0, 1e-3, 4)
        ua, ub = a.step(t, y), Controller.step(b, t, y.copy())
        np.testing.assert_array_equal(ua, ub)
        if k in (40, 80):                                   # refused: the same error, nothing moved
            for bad_t, bad_y in ((t + 0.005, np.array([0.1, np.nan, 0.0, 0.0])), (t, y),
                                 (t + 0.005, np.array([0.1, np.inf, 0.0, 0.0]))):
                with pytest.raises(MeasurementError) as ea:
                    a.step(bad_t, bad_y)
                with pytest.raises(MeasurementError) as eb:
                    Controller.step(b, bad_t, bad_y)
                assert str(ea.value) == str(eb.value)
        X = X + 0.01 * np.array([X[2], X[3], -X[0], -X[1]])
    np.testing.assert_array_equal(getattr(a, "theta", np.zeros(1)), getattr(b, "theta", np.zeros(1)))
    a.nan_is_lost = b.nan_is_lost = True
    lost = np.array([np.nan, np.nan, np.nan, np.nan])
    np.testing.assert_array_equal(a.step(1.2, lost), Controller.step(b, 1.2, lost.copy()))
    np.testing.assert_array_equal(a.step(1.21, X), Controller.step(b, 1.21, X.copy()))


def test_a_late_sample_is_split_into_forgetting_steps_and_an_absurd_gap_refused():
    """Settings with β0 · sim.dt > 1 are refused when read; a controller's period is whatever step() is called
    at, so a late sample (β0Δt = 1.5) takes the Γ step as ⌈β0Δt⌉ = 2 steps (the gain's own test holds them to
    two steps of Δt/2) and ‖Γ‖ stays below κ0; a gap of more than 1000 forgetting time constants is refused,
    through step() and the compiled loop alike."""
    import dataclasses as dc

    from lbdnn.errors import ControllerError, LbdnnError
    from lbdnn.experiments import registry

    cfg = short_cfg(dt=0.001)                             # valid as read: 150 · 0.001 ≤ 1
    cfg = dc.replace(cfg, gains=dc.replace(cfg.gains, beta0=150.0))
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    ctrl = common.build_controller(cfg, "composite", plant, ref)
    X = np.array([0.2, -0.1, 0.0, 0.1])
    ctrl.step(0.0, X)
    ctrl.step(0.01, X)                                    # 150 · 0.01 = 1.5: two steps of 0.005
    gain = ctrl.adaptation.gain
    assert gain.updates == 2
    assert np.linalg.eigvalsh(gain.Gamma)[-1] <= gain.ub_max * (1 + 1e-12) and gain.ub_max < cfg.gains.kappa0
    ctrl.reset()
    ctrl.step(0.0, X)
    with pytest.raises(ControllerError, match=r"more than 1000 forgetting time constants \(β0 · Δt > 1000\)"):
        ctrl.step(7.0, X)                                 # 150 · 7 = 1050
    from lbdnn.controllers.feedback import composite_controller
    from lbdnn.network import MLP

    net = MLP(4, 2, 2, 5)                                  # β0 = 2e5 at the simulation's 0.01 s: 2000
    fast = composite_controller(plant, ref, net, np.zeros(net.num_params), **_factory_args(cfg, beta0=2e5))
    with pytest.raises(LbdnnError, match=r"β0 · Δt > 1000"):
        simulate(plant, fast, ref, X[:2], X[2:], SimulationOptions(duration=0.1, dt=0.01))


def _factory_args(cfg, **over):
    g = cfg.gains
    args = dict(alpha1=g.alpha1, alpha2=g.alpha2, alpha3=g.alpha3, k_r=g.k_r, k_f=g.k_f, k_theta=g.k_theta,
                gamma0=g.gamma0, beta0=g.beta0, kappa0=g.kappa0, gamma_min=g.gamma_min,
                gamma_max=g.gamma_max_value, theta_bar=g.theta_bar, proj_eps=g.proj_eps)
    args.update(over)
    return args


@pytest.mark.parametrize("theta0, over, field, message", [
    (np.zeros(3), {}, "theta0", r"must have the network's p = 67 parameters, shape \(67,\), got shape \(3,\)"),
    (np.full(67, np.nan), {}, "theta0", "must be finite, got 67 non-finite entries"),
    (np.full(67, 100.0), {}, "theta_bar", r"must exceed ‖θ̂\(0\)‖ = 818.5, got 100.0"),
    (None, dict(alpha1=-1.0), "alpha1", "must be > 0 and finite, got -1.0"),
    (None, dict(k_f=float("nan")), "k_f", "must be > 0 and finite, got nan"),
    (None, dict(k_theta=-1e-4), "k_theta", "must be ≥ 0 and finite"),
    (None, dict(beta0="10"), "beta0", "must be a number, got str '10'"),
    (None, dict(kappa0=0.5), "kappa0", "must be > ‖Γ\\(0\\)‖ = gamma0 = 1.0, got 0.5"),
    (None, dict(gamma_min=2.0), "gamma_min", "must be < ‖Γ\\(0\\)‖ = gamma0 = 1.0, got 2.0"),
    (None, dict(gamma_max=1.5), "gamma_max", "must be ≥ kappa0 = 2.0, got 1.5"),
    (None, dict(gamma0=-np.eye(67)), "gamma0", "Γ\\(0\\) must be positive definite, its least eigenvalue is -1"),
    (None, dict(gamma0=np.diag(np.linspace(0.5, 3.0, 67))), "kappa0", "must be > λ_max\\(Γ\\(0\\)\\) = 3, got 2.0"),
    (None, dict(gamma0=np.diag(np.linspace(0.5, 1.5, 67)) + np.triu(np.full((67, 67), 1e-3), 1)), "gamma0",
     "a matrix Γ\\(0\\) must be symmetric, got max \\|Γ − Γᵀ\\| = 0.001"),
    (None, dict(gamma0=np.full((67, 67), np.nan)), "gamma0", "a matrix Γ\\(0\\) must be square and finite"),
])
def test_controller_factories_refuse_what_the_settings_refuse_naming_the_field(theta0, over, field, message):
    """composite_controller / tracking_controller from Python check the gains with the settings' rules (one
    function) and θ̂(0) against the network — a θ̂(0) of 3 entries for p = 67 was accepted and the compiled
    step wrote past it (the process aborted: "free(): invalid next size")."""
    from lbdnn.controllers.feedback import composite_controller, tracking_controller
    from lbdnn.errors import SettingsError
    from lbdnn.network import MLP

    cfg = preset("two-link", "paper")
    plant, ref, net = TwoLink(), TwoLinkReference(), MLP(4, 2, 2, 5)
    th = np.zeros(net.num_params) if theta0 is None else theta0
    with pytest.raises(SettingsError, match=rf"^{field}: {message}"):
        composite_controller(plant, ref, net, th, **_factory_args(cfg, **over))
    tracking_keys = ("alpha1", "k_r", "k_theta", "gamma0", "theta_bar", "proj_eps")
    if all(k in tracking_keys for k in over) and field in tracking_keys + ("theta0",):
        args = {k: v for k, v in _factory_args(cfg, **over).items() if k in tracking_keys}
        with pytest.raises(SettingsError, match=rf"^{field}: "):
            tracking_controller(plant, ref, net, th, **args)


def test_pd_and_observer_controllers_refuse_bad_gains_naming_them():
    from lbdnn.errors import SettingsError

    with pytest.raises(SettingsError, match=r"^k_r: must be > 0 and finite, got 0.0"):
        PDController(TwoLink(), TwoLinkReference(), 5.0, 0.0)
    with pytest.raises(SettingsError, match=r"^alpha2: must be > 0 and finite, got inf"):
        ObserverBasedController(TwoLink(), TwoLinkReference(), 5.0, 5.0, float("inf"), 10.0)


def test_a_controller_built_from_parts_that_do_not_fit_is_refused_naming_the_part():
    """Built by hand (do-mpc style), a law, gain, monitor or observer of another size than the network or the
    plant was read out of bounds by the compiled step ("S is not positive definite", or nothing said);
    each is named at construction, and a part swapped in later when the step is next prepared."""
    from lbdnn.adaptation import BallProjection, CompositeAdaptation, LeastSquaresGain, StateDerivativeObserver
    from lbdnn.adaptation.diagnostics import ExcitationMonitor
    from lbdnn.controllers.feedback import LbDNNController
    from lbdnn.errors import SettingsError
    from lbdnn.network import MLP

    net = MLP(4, 2, 2, 5)
    p = net.num_params

    def law(theta_p, gain_p):
        return CompositeAdaptation(np.zeros(theta_p), LeastSquaresGain(gain_p, 1.0, 10, 2, 1e-5, 4), 20, 1e-4,
                                   BallProjection(100, 1))

    def build(ad, obs_n=2, monitor=None):
        return LbDNNController(TwoLink(), TwoLinkReference(), net, ad, 5, 5, method="composite",
                               observer=StateDerivativeObserver(obs_n, 5, 10, 10), excitation=monitor)

    with pytest.raises(SettingsError, match=rf"^adaptation.gain: Γ is 10 × 10; the network has p = {p}"):
        build(law(p, 10))
    with pytest.raises(SettingsError, match=rf"^adaptation: θ̂\(0\) has 5 entries; the network has p = {p}"):
        build(law(5, 5))
    with pytest.raises(SettingsError, match=rf"^excitation: the monitor is made for p = 7; the network has p = {p}"):
        build(law(p, p), monitor=ExcitationMonitor(7, 1.0, 1e-6))
    with pytest.raises(SettingsError, match=r"^observer: the observer has n = 6; the plant has n = 2"):
        build(law(p, p), obs_n=6)
    ctrl = build(law(p, p), monitor=ExcitationMonitor(p, 1.0, 1e-6))
    X = np.array([0.2, -0.1, 0.0, 0.1])
    ctrl.step(0.0, X)
    ctrl.excitation = ExcitationMonitor(7, 1.0, 1e-6)
    with pytest.raises(SettingsError, match=r"^excitation: the monitor is made for p = 7"):
        ctrl.step(0.01, X)
    with pytest.raises(SettingsError, match=r"^excitation: "):
        ctrl.reset()


def test_controller_factories_take_what_is_valid_in_every_form():
    """0-d arrays and numpy scalars are numbers; a Γ(0) = Q D Qᵀ symmetric to rounding is symmetric; α3 = 0
    (no prediction error: an ablation) and γ_min = 0 (no lower bound) are gains."""
    from lbdnn.controllers.feedback import composite_controller
    from lbdnn.network import MLP

    cfg = preset("two-link", "paper")
    plant, ref, net = TwoLink(), TwoLinkReference(), MLP(4, 2, 2, 5)
    p = net.num_params
    Q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(p, p)))
    G0 = Q @ np.diag(np.linspace(0.5, 1.5, p)) @ Q.T
    assert 0 < np.max(np.abs(G0 - G0.T)) < 1e-14
    X = np.array([0.2, -0.1, 0.0, 0.1])
    for over in (dict(gamma0=G0), dict(alpha1=np.array(5.0), k_r=np.float32(5.0), beta0=np.int64(10)),
                 dict(alpha3=0.0, gamma_min=0.0)):
        ctrl = composite_controller(plant, ref, net, np.zeros(p), **_factory_args(cfg, **over))
        ctrl.step(0.0, X)
        assert np.all(np.isfinite(ctrl.step(0.01, X)))
    res = simulate(plant, PDController(plant, ref, 5.0, 5.0), ref, [0.1, 0.0], [0.0, 0.0],
                   SimulationOptions(duration=0.1, dt=np.array(0.01), divergence_bound=float("inf")))
    assert res.x.shape[0] == 10


def test_finish_past_the_forgetting_bound_names_the_failure_as_step_does():
    """finish(t) applies the last sample's update over t − t_last: a gap past 1000 forgetting time constants
    is a ControllerError (a bare ValueError escaped before), a shorter one is split as step() splits it."""
    import dataclasses as dc

    from lbdnn.errors import ControllerError
    from lbdnn.experiments import registry

    cfg = short_cfg(dt=0.001)
    cfg = dc.replace(cfg, gains=dc.replace(cfg.gains, beta0=150.0))
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    X = np.array([0.2, -0.1, 0.0, 0.1])
    ctrl = common.build_controller(cfg, "composite", plant, ref)
    ctrl.step(0.0, X)
    with pytest.raises(ControllerError, match=r"β0 · Δt > 1000"):
        ctrl.finish(10.0)
    ctrl = common.build_controller(cfg, "composite", plant, ref)
    ctrl.step(0.0, X)
    ctrl.finish(0.05)                                     # 150 · 0.05 = 7.5: eight steps
    assert ctrl.adaptation.gain.updates == 8


def test_the_factories_name_their_own_keywords_for_the_monitor():
    """The excitation monitor's arguments, refused by its constructor, are named as the factories' keywords."""
    from lbdnn.controllers.feedback import composite_controller, tracking_controller
    from lbdnn.errors import SettingsError
    from lbdnn.network import MLP

    cfg = preset("two-link", "paper")
    plant, ref, net = TwoLink(), TwoLinkReference(), MLP(4, 2, 2, 5)
    args = _factory_args(cfg)
    tracking = {k: args[k] for k in ("alpha1", "k_r", "k_theta", "gamma0", "theta_bar", "proj_eps")}
    for kw, field in ((dict(excitation_threshold="1e-6"), "excitation_threshold"),
                      (dict(excitation_window=True), "excitation_window")):
        for make in (lambda: composite_controller(plant, ref, net, np.zeros(net.num_params), **args, **kw),
                     lambda: tracking_controller(plant, ref, net, np.zeros(net.num_params), **tracking, **kw)):
            with pytest.raises(SettingsError, match=rf"^{field}: must be a number"):
                make()


def test_steps_and_finish_after_finish_are_refused_until_reset():
    """finish(t) advances the states to t: a step at or before t went back in time silently, as did a second
    finish at the same t; a later step, or a later finish, is fine, and reset() starts again."""
    from lbdnn.errors import MeasurementError

    cfg = preset("two-link", "paper")
    plant, ref = TwoLink(), TwoLinkReference()
    y = np.array([0.2, -0.1, 0.0, 0.1])
    for method in ("composite", "pd"):
        ctrl = common.build_controller(cfg, method, plant, ref)
        ctrl.step(0.0, y)
        ctrl.finish(0.01)
        with pytest.raises(MeasurementError, match=r"finish: t = 0.01 must come after the last finish"):
            ctrl.finish(0.01)
        for t in (0.005, 0.01):
            with pytest.raises(MeasurementError, match=r"does not come after finish\(t = 0.01\)"):
                ctrl.step(t, y)
        assert ctrl.step(0.02, y) is not None
        ctrl.finish(0.03)
        ctrl.reset()
        assert ctrl.step(0.0, y) is not None


def test_controllers_refuse_what_is_not_a_plant_or_a_reference_and_complex_theta0():
    from lbdnn.controllers.feedback import check_theta0
    from lbdnn.errors import SettingsError

    with pytest.raises(SettingsError, match=r"^plant: must be a Plant \(with n, m, g\), got str"):
        PDController("TwoLink", TwoLinkReference(), 5.0, 5.0)
    with pytest.raises(SettingsError, match=r"^reference: must be a Reference \(with n, at\), got NoneType"):
        PDController(TwoLink(), None, 5.0, 5.0)
    with pytest.raises(SettingsError, match=r"^theta0: must be real numbers, got a complex array"):
        check_theta0(np.zeros(5, complex), 5, 10.0)
    with pytest.raises(SettingsError, match=r"^theta_bar: must exceed ‖θ̂\(0\)‖ = 2.236e\+300"):
        check_theta0(np.full(5, 1e300), 5, 10.0)        # its norm without an overflow (warning)


def _live_composite():
    """A composite controller of the two-link after one sample, and that sample's measurement."""
    from lbdnn import MLP
    from lbdnn.controllers import composite_controller

    net = MLP(4, 2, 2, 3)
    c = composite_controller(TwoLink(), TwoLinkReference(), net, net.init_params(np.random.default_rng(0)),
                             alpha1=5.0, alpha2=10.0, alpha3=20.0, k_r=5.0, k_f=10.0, k_theta=1e-4, gamma0=1.0,
                             beta0=1.0, kappa0=2.0, gamma_min=1e-6, gamma_max=10.0, theta_bar=100.0, proj_eps=1.0)
    y = np.array([0.1, 0.2, 0.0, 0.0])
    c.step(0.0, y)
    return c, y


@pytest.mark.parametrize("target,attr,value,field,message", [
    # θ̂ of another length was read (or written) past its end by the compiled step: u changed from process to process
    ("adaptation", "theta", np.zeros(5), "adaptation.theta", r"must have shape \(35,\), got \(5,\)"),
    ("adaptation", "theta", np.zeros((35, 1)), "adaptation.theta", r"must have shape \(35,\)"),
    ("adaptation", "theta", np.full(35, 50.0), "adaptation.theta", "must lie in the projection's ball"),
    ("adaptation", "theta", np.full(35, np.nan), "adaptation.theta", "must be finite"),
    # gains the compiled step read unchecked: NaN, negative or a string were taken (β0 = NaN as 0, silently)
    ("gain", "beta0", float("nan"), "adaptation.gain.beta0", "must be ≥ 0 and finite"),
    ("gain", "kappa0", -2.0, "adaptation.gain.kappa0", "must be > 0"),
    ("gain", "lambda_max", "3", "adaptation.gain.lambda_max", "must be a number"),
    ("controller", "alpha1", float("nan"), "alpha1", "must be > 0 and finite"),
    ("controller", "k_r", "5", "k_r", "must be a number"),
    ("controller", "alpha1", np.array([1.0, 2.0]), "alpha1", "must be a number"),
    ("observer", "k_f", -10.0, "observer.k_f", "must be > 0"),
    ("adaptation", "k_theta", -1.0, "adaptation.k_theta", "must be ≥ 0"),
    ("projection", "theta_bar", 0.0, "adaptation.projection.theta_bar", "must be > 0"),
])
def test_a_gain_or_theta_written_between_samples_meets_its_rule(target, attr, value, field, message):
    from lbdnn.errors import SettingsError

    c, y = _live_composite()
    obj = {"controller": c, "adaptation": c.adaptation, "gain": c.adaptation.gain, "observer": c.observer,
           "projection": c.adaptation.projection}[target]
    before = getattr(obj, attr)
    with pytest.raises(SettingsError, match=rf"^{field}: {message}"):
        setattr(obj, attr, value)
    assert getattr(obj, attr) is before          # nothing was stored
    assert np.all(np.isfinite(c.step(0.01, y)))


def test_theta_written_between_samples_is_what_the_next_sample_uses():
    c, y = _live_composite()
    ref, _ = _live_composite()
    untouched, _ = _live_composite()
    theta = 0.5 * c.adaptation.theta
    c.adaptation.theta = theta.tolist()          # converted to a copy of p floats
    ref.adaptation.theta = theta
    assert ref.adaptation.theta is not theta and np.array_equal(ref.adaptation.theta, theta)
    u = c.step(0.01, y)
    np.testing.assert_array_equal(u, ref.step(0.01, y))
    assert not np.array_equal(u, untouched.step(0.01, y))      # the write took effect


def test_theta_read_from_a_projecting_law_can_be_written_back():
    """The radial clip leaves ‖θ̂‖ a rounding error above θ̄ + ε: writing back what was read must not be refused,
    and reset() after a smaller θ̄ restores θ̂(0) (it is not a write from outside)."""
    c, y = _live_composite()
    c.adaptation.projection.theta_bar = 0.3
    for k in range(1, 200):
        c.step(0.01 * k, y)
        c.adaptation.theta = c.adaptation.theta.copy()
    c.reset()
    np.testing.assert_array_equal(c.adaptation.theta, c.adaptation.theta0)


def test_a_smaller_ball_moves_the_projection_radius_the_step_reads():
    """θ̄ written between samples: the radius and boundary layer derived from it follow (they were cached:
    ‖θ̂‖ = 14.2 after θ̄ = 0.01), and the next sample keeps ‖θ̂‖ ≤ θ̄ + ε."""
    c, y = _live_composite()
    pr = c.adaptation.projection
    pr.theta_bar = 0.01
    assert pr.radius == 0.01 + pr.eps and pr._den == pr.eps ** 2 + 2 * pr.eps * 0.01
    for k in range(1, 20):
        c.step(0.01 * k, y)
    assert np.linalg.norm(c.adaptation.theta) <= pr.radius * (1 + 1e-12)


@pytest.mark.parametrize("measurement,what", [
    (np.array([1j, 0, 0, 0]), "complex numbers"),        # the imaginary part was dropped (a ComplexWarning)
    (["0.1", "0", "0", "0"], "strings"),                  # parsed as numbers
    (np.array([True, False, True, False]), "booleans"),
])
def test_measurements_that_are_not_real_numbers_are_refused(measurement, what):
    c, _ = _live_composite()
    with pytest.raises(MeasurementError, match=rf"measurement must be 4 real numbers .* \({what}"):
        c.step(0.01, measurement)


@pytest.mark.parametrize("swap,field,message", [
    (lambda c: setattr(c, "excitation", "x"), "excitation", "must be an ExcitationMonitor or None, got str"),
    # without its observer the composite law read the prediction error as 0: another law, silently
    (lambda c: setattr(c, "observer", None), "observer", "the composite law's prediction error needs a"),
    (lambda c: setattr(c, "network", "x"), "network", r"must be a network \(with input_size, .*got str"),
    (lambda c: setattr(c.adaptation, "gain", None), "adaptation.gain", "must be a LeastSquaresGain"),
    (lambda c: setattr(c.adaptation, "projection", None), "adaptation.projection", "must be a BallProjection"),
    (lambda c: setattr(c, "plant", "x"), "plant", r"must be a Plant \(with n, m, g\), got str"),
    (lambda c: setattr(c, "reference", 3), "reference", r"must be a Reference \(with n, at\), got int"),
])
def test_a_part_swapped_in_between_samples_is_checked(swap, field, message):
    """Parts written after construction were used unchecked: a raw AttributeError or TypeError from deep in the
    step, or, for a composite law without its observer, a silently different law."""
    from lbdnn.errors import SettingsError

    c, y = _live_composite()
    with pytest.raises(SettingsError, match=rf"^{field}: {message}"):
        swap(c)
        c.step(0.01, y)
