"""``lbdnn bench`` end to end, and the fast paths against the reference transcriptions."""
import json
from dataclasses import replace

import numpy as np
import pytest

from lbdnn.adaptation import BallProjection, CompositeAdaptation, LeastSquaresGain
from lbdnn.cli import main

CASE_KEYS = {"name": str, "p": int, "step_us_median": float, "step_us_p95": float, "floor_us": float,
             "sim_100s_s": float}


def test_naive_gain_benchmark_quick():
    """benchmarks/bench_naive_gain.py (outside the package) runs and reports the naive order slower."""
    import pathlib
    import subprocess
    import sys

    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "bench_naive_gain.py"
    proc = subprocess.run([sys.executable, str(script), "--quick", "--cases", "two-link-5x5"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    (row,) = [r for r in proc.stdout.splitlines() if r.startswith("| two-link 5x5 |")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "157" and float(cells[2]) > 0 and float(cells[3]) > 0
    bad = subprocess.run([sys.executable, str(script), "--cases", "nope"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "unknown case" in bad.stderr


def test_bench_quick_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert set(data) >= {"cases", "machine"}
    assert [c["name"] for c in data["cases"]] == ["two-link 5x5", "uuv 5x5", "two-link 10x10", "two-link resnet 5x5",
                                                  "duffing-vdp 2x10", "panda 5x5"]
    assert [c["p"] for c in data["cases"]][:3] == [157, 221, 1062]
    from lbdnn.network import MLP

    assert data["cases"][4]["p"] == MLP.count_params(4, 2, 2, 10)   # examples/duffing_vdp.toml: 2 layers of 10
    for case in data["cases"]:
        for key, tp in CASE_KEYS.items():
            assert isinstance(case[key], tp), (key, case[key])
        for key in ("step_us_median", "step_us_p95", "floor_us", "sim_100s_s"):
            assert np.isfinite(case[key]) and case[key] > 0, key
        assert case["step_us_p95"] >= case["step_us_median"]
        assert case["sim_100s_s"] == float(np.median(case["sim_100s_runs_s"]))
        assert set(case["parts_us_median"]) == {"network", "gamma", "theta", "observer", "diagnostics", "control"}
        # every case runs the composite law with its monitor: the thread's work per window is timed too
        assert case["diagnostics_window_ms"] > 0 and case["diagnostics_window_samples"] >= 1
        assert case["diagnostics_per_step_us"] == pytest.approx(
            1e3 * case["diagnostics_window_ms"] / case["diagnostics_window_samples"])
        if case["diagnostics_run_window_ms"] is not None:     # a run long enough to close a window
            assert case["diagnostics_run_window_ms"] > 0
            assert case["diagnostics_run_per_step_us"] == pytest.approx(
                1e3 * case["diagnostics_run_window_ms"] / case["diagnostics_window_samples"])
    m = data["machine"]
    assert m["matmul_GFLOPs"] > 0 and all(v > 0 for v in m["copy_bandwidth_GBps"].values())
    printed = capsys.readouterr().out
    assert "| two-link 10x10 | 1062 |" in printed and "naive" not in printed   # benchmarks/bench_naive_gain.py
    for case in data["cases"]:
        # CasADi is a dependency: the autodiff variant always runs
        assert case["autodiff_step_us_median"]["casadi"] > 0
    assert "CPU/floor" in printed and "diagnostics per step, on their thread" in printed
    assert data["run_two_link_s"] is None   # --quick leaves out the whole run


def test_floor_is_a_lower_bound_and_a_ratio_below_it_is_called_a_fault():
    from lbdnn.bench import _ratio, floor_us

    machine = {"copy_bandwidth_GBps": {"157": 10.0}, "matmul_GFLOPs": 50.0}
    full, mem, flop = floor_us(157, 2, machine)
    packed, mem_packed, flop_packed = floor_us(157, 2, machine, packed=True)
    assert full == max(mem, flop) and packed <= full and flop_packed == flop
    assert mem_packed == pytest.approx(mem * (157 + 1) / (2 * 157))
    assert "measurement fault" in _ratio(0.95) and "fault" not in _ratio(1.3)


def test_bench_rejects_unknown_case(capsys):
    assert main(["bench", "--quick", "--cases", "pendulum"]) == 2


# ----------------------------------------------------------------------------- fast path == reference path

def _closed_loop(experiment, fast, steps, layers=5, neurons=5):
    from lbdnn.experiments import preset
    from lbdnn.experiments.common import build_controller
    from lbdnn.experiments.registry import build_plant, build_reference
    from lbdnn.simulator import SimulationOptions, simulate

    cfg = preset(experiment)
    cfg = replace(cfg, network=replace(cfg.network, hidden_layers=layers, neurons=neurons))
    plant, ref = build_plant(cfg), build_reference(cfg)
    ctrl = build_controller(cfg, "composite", plant, ref)
    ctrl.adaptation.fast = fast
    ctrl.adaptation.gain.fast = fast
    res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, SimulationOptions(duration=steps * cfg.sim.dt))
    gain = ctrl.adaptation.gain
    return res, ctrl.theta.copy(), gain.Gamma.copy(), gain


def _close(a, b, tol=1e-10):
    a, b = np.asarray(a), np.asarray(b)
    scale = max(1.0, float(np.abs(b).max()))
    err = float(np.abs(a - b).max())
    assert err <= tol * scale, f"max |fast − reference| = {err:.3g} (scale {scale:.3g})"


@pytest.mark.parametrize("experiment,steps,layers,neurons",
                         [("two-link", 1000, 5, 5), ("uuv", 1000, 5, 5), ("two-link", 100, 10, 10)])
def test_fast_path_matches_reference_closed_loop(experiment, steps, layers, neurons):
    """1,000-step closed loop (100 at p = 1062): x, u, Φ, θ̂ and Γ agree to 1e-10."""
    ref = _closed_loop(experiment, False, steps, layers, neurons)
    fast = _closed_loop(experiment, True, steps, layers, neurons)
    for a, b in ((fast[0].x, ref[0].x), (fast[0].xd, ref[0].xd), (fast[0].u, ref[0].u),
                 (fast[0].f_est, ref[0].f_est), (fast[1], ref[1]), (fast[2], ref[2])):
        _close(a, b)
    assert fast[3].updates == ref[3].updates == steps   # the last sample's update is applied at t = T
    assert abs(fast[3].ub_max - ref[3].ub_max) <= 1e-10 * ref[3].ub_max


@pytest.mark.parametrize("seed", range(6))
def test_fast_gain_matches_reference_on_adversarial_data(seed):
    """Certificate branch, exact-check branch and freezing all agree with the reference."""
    rng = np.random.default_rng(seed)
    p, n = 9, int(rng.integers(1, 4))
    lo = [1e-4, 0.05][seed % 2]
    gains = [LeastSquaresGain(p, 1.0, beta0=10.0, kappa0=2.0, lambda_min=lo, lambda_max=4.0, fast=f)
             for f in (False, True)]
    for _ in range(120):
        H = rng.normal(size=(n, p)) * rng.choice([0.0, 1e-2, 1.0, 10.0, 40.0])
        dt = rng.choice([1e-3, 0.01, 0.1])   # β0Δt ≤ 1
        applied = [g.update(H, dt) for g in gains]
        assert applied[0] == applied[1]
        ref, fast = gains
        assert ref.frozen == fast.frozen and ref.exact_checks == fast.exact_checks
        _close(fast.Gamma, ref.Gamma)
        _close([fast.ub_max, fast.ub_inv], [ref.ub_max, ref.ub_inv])
        np.testing.assert_array_equal(fast.Gamma, fast.Gamma.T)
    assert gains[1].exact_checks > 0 or seed % 2 == 0


def test_fast_composite_matches_reference_with_projection_active():
    rng = np.random.default_rng(3)
    p = 12
    theta0 = rng.normal(size=p)
    theta0 *= 1.9 / np.linalg.norm(theta0)
    laws = [CompositeAdaptation(theta0, LeastSquaresGain(p, 1.0, 10.0, 2.0, 1e-6, 4.0, fast=f), alpha3=20.0,
                                k_theta=1e-4, projection=BallProjection(2.0, 0.5), fast=f) for f in (False, True)]
    for _ in range(200):
        H, r, E = rng.normal(size=(2, p)) * 3, rng.normal(size=2) * 5, rng.normal(size=2) * 5
        for law in laws:
            law.update(0.01, H, r, E)
        _close(laws[1].theta, laws[0].theta)
    assert laws[0].projection.active_steps == laws[1].projection.active_steps > 0


def test_numpy_ops_match_plain_numpy():
    """The scalar fast paths of NumpyOps against plain numpy (two-link f, g; 2×2 solves)."""
    from lbdnn.plants import TwoLink
    from lbdnn.plants.ops import NUMPY

    rng = np.random.default_rng(0)
    plant = TwoLink()
    p = plant.params
    for _ in range(50):
        x, xd = rng.normal(size=2), rng.normal(size=2) * 3
        c2, s2 = np.cos(x[1]), np.sin(x[1])
        M = np.array([[p.p1 + 2 * p.p3 * c2, p.p2 + p.p3 * c2], [p.p2 + p.p3 * c2, p.p2]])
        C = np.array([[-p.p3 * s2 * xd[1], -p.p3 * s2 * (xd[0] + xd[1])], [p.p3 * s2 * xd[0], 0.0]])
        f, g = plant.fg(x, xd)
        np.testing.assert_allclose(f, -np.linalg.solve(M, C @ xd + np.diag([p.f1, p.f2]) @ xd), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(g, np.linalg.inv(M), rtol=1e-13, atol=1e-13)
        A, B = rng.normal(size=(2, 2)), rng.normal(size=(2, 3))
        np.testing.assert_allclose(NUMPY.solve(A, B), np.linalg.solve(A, B), rtol=1e-10, atol=1e-12)
    assert NUMPY.index(np.arange(3.0), 1) == 1.0 and NUMPY.eye(3).sum() == 3.0
    np.testing.assert_array_equal(NUMPY.diag([1.0, 2.0]), np.diag([1.0, 2.0]))
    np.testing.assert_array_equal(NUMPY.sin(np.array([0.0, 1.0])), np.sin([0.0, 1.0]))
    with pytest.raises(np.linalg.LinAlgError):
        NUMPY.solve(np.ones((2, 2)), np.ones(2))
