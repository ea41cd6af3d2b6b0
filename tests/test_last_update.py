"""θ̂ at the end of a run and at the start of an outage include the last feedback sample's update (issue 15,
item 9), checked against the controller's ordinary closed-loop step as the oracle: a closed-loop step at
time t first advances the states with the previous sample's data, so θ̂ right after it is θ̂(t)."""
from dataclasses import replace

import numpy as np
import pytest

from lbdnn.experiments import preset
from lbdnn.experiments import common
from lbdnn.experiments.common import build_controller, sim_options
from lbdnn.experiments.registry import build_plant, build_reference
from lbdnn.simulator import FeedbackSchedule, simulate


def _setup(method, duration):
    cfg = preset("two-link")
    cfg = replace(cfg, sim=replace(cfg.sim, duration=duration, noise=False))
    plant, ref = build_plant(cfg), build_reference(cfg)
    return cfg, plant, ref


def _replay(cfg, plant, ref, method, res, upto):
    """A fresh controller stepped with the run's true states at samples 0..upto (inclusive)."""
    ctrl = build_controller(cfg, method, plant, ref)
    X = np.hstack([res.x, res.xd])
    theta_before = None
    for k in range(upto + 1):
        if k == upto:
            theta_before = ctrl.theta.copy()
        ctrl.step(res.t[k], X[k] if k < len(X) else res.final_state)
    return ctrl, theta_before


@pytest.mark.parametrize("method", ["composite", "tracking"])
def test_final_theta_and_test_error_are_after_the_last_update(method):
    cfg, plant, ref = _setup(method, 1.0)
    pts = common.test_set(cfg, ref)
    ctrl = build_controller(cfg, method, plant, ref)
    res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, sim_options(cfg, ref), test_points=pts)
    N = len(res.t)
    # oracle: one more closed-loop step at t = T (with the state at T) advances θ̂ over the last period
    oracle = build_controller(cfg, method, plant, ref)
    X = np.hstack([res.x, res.xd])
    for k in range(N):
        oracle.step(res.t[k], X[k])
    before = oracle.theta.copy()
    oracle.step(res.t[-1] + cfg.sim.dt, res.final_state)
    np.testing.assert_allclose(res.theta, oracle.theta, rtol=0, atol=1e-13)
    assert np.abs(before - oracle.theta).max() > 1e-9     # the last update is not negligible: the test can fail
    f_test = plant.f_batch(pts)
    expected = float(np.mean(np.linalg.norm(f_test - oracle.network.forward_batch(pts, oracle.theta), axis=1)))
    assert res.test_t[-1] == pytest.approx(1.0)
    assert res.test_err[-1] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("method", ["composite", "tracking"])
def test_open_loop_law_starts_from_theta_at_t_loss(method):
    cfg, plant, ref = _setup(method, 1.5)
    t_loss = 1.0
    opt = replace(sim_options(cfg, ref), feedback=FeedbackSchedule(((t_loss, 1.3),)))
    res = simulate(plant, build_controller(cfg, method, plant, ref), ref, cfg.x0, cfg.xd0, opt)
    k = int(round(t_loss / cfg.sim.dt))
    assert res.lost[k] and not res.lost[k - 1]
    # oracle: a closed-loop step at t_loss (the outage run is closed-loop until then) gives θ̂(t_loss)
    oracle, older = _replay(cfg, plant, ref, method, res, k)
    xr, vr, ar = ref(res.t[k])
    g = plant.g(xr, vr)

    def open_loop(theta):
        return np.linalg.solve(g, ar - oracle.network.forward(np.concatenate((xr, vr)), theta))

    np.testing.assert_allclose(res.u[k], open_loop(oracle.theta), rtol=0, atol=1e-12)
    assert np.abs(open_loop(older) - open_loop(oracle.theta)).max() > 1e-9   # θ̂ one step older differs
    # and the law holds θ̂(t_loss) through the outage
    kk = k + 10
    xr, vr, ar = ref(res.t[kk])
    u = np.linalg.solve(plant.g(xr, vr), ar - oracle.network.forward(np.concatenate((xr, vr)), oracle.theta))
    np.testing.assert_allclose(res.u[kk], u, rtol=0, atol=1e-12)
