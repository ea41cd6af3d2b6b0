"""The closed loops whose logs are frozen in ``tests/golden/`` (see ``scripts/make_golden.py``).

Each case is a settings mapping run for 1,000 noisy control periods; the golden files were written by the
tree *before* the engine was unified, so any later change of the numbers — a reordered sum included — shows
up here first.  Every plant × method the fast loop serves is a case: both paper plants, a user plant (the
Duffing–van der Pol example), the ResNet, feedback loss, NaN dropouts, spikes, a stuck sensor, actuator
saturation with and without ``report_applied``, parameter drift.
"""
from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).resolve().parent / "golden"
STEPS = 1000
THIN = 4
LAW_METHODS = ("composite", "tracking", "observer", "pd")


def _two_link(**extra):
    return {"experiment": "two-link", "sim": {"duration": STEPS * 0.01, **extra.pop("sim", {})}, **extra}


_FAULTS = {
    "dropout": {"intervals": [[2.0, 2.5]], "probability": 0.02, "mode": "nan"},
    "spikes": {"probability": 0.01, "magnitude": 5.0},
    "stuck": {"start": 6.0, "duration": 0.5, "entries": [1]},
    "actuator": {"limit": 60.0, "rate": 4000.0},
}

CASES: dict[str, tuple[dict, tuple[str, ...]]] = {
    "two_link": (_two_link(), LAW_METHODS),
    "two_link_loss": (_two_link(sim={"feedback_loss": [[4.0, 6.0]]}), LAW_METHODS),
    "two_link_resnet": (_two_link(network={"architecture": "resnet"}), ("composite", "tracking")),
    "two_link_faults": (_two_link(faults=_FAULTS), LAW_METHODS),
    "two_link_antiwindup": (_two_link(faults={"actuator": {"limit": 40.0, "report_applied": True}}), LAW_METHODS),
    "two_link_drift": (_two_link(faults={"drift": {"parameters": ["f1"], "factor": 1.5, "t_start": 2.0,
                                                    "t_end": 8.0}}), LAW_METHODS),
    "uuv": ({"experiment": "uuv", "sim": {"duration": STEPS * 0.01, "feedback_loss": [[6.0, 7.0]]}}, LAW_METHODS),
    "duffing": ({"experiment": "custom", "plant": str(ROOT / "examples/duffing_vdp.py") + ":DuffingVanDerPol",
                 "reference": str(ROOT / "examples/duffing_vdp.py") + ":TwoToneReference",
                 "x0": [0.5, -0.5], "xd0": [0.0, 0.0], "gains": {"alpha1": 5.0, "k_r": 5.0},
                 "network": {"hidden_layers": 2, "neurons": 10}, "sim": {"duration": STEPS * 0.01},
                 "metrics": {"test_half_width": 0.25}}, LAW_METHODS),
}


def run_case(name: str, method: str) -> dict:
    """The arrays of one case's run (the same call made the golden file and the test)."""
    import numpy as np

    from lbdnn.experiments import from_dict
    from lbdnn.experiments.runner import run_method

    data, _ = CASES[name]
    cfg = from_dict({**data, "methods": [method]})
    res, metrics = run_method(cfg, method)
    if res is None:
        raise AssertionError(f"{name}/{method} failed: {metrics.get('error')}")
    series = {"x": res.x, "xd": res.xd, "u": res.u, "f_true": res.f_true}   # one row per control period
    if res.f_est is not None:
        series["f_est"] = res.f_est
    for key, val in res.diagnostics.items():
        series[f"diag_{key}"] = val
    # Every THIN-th sample and the last one: a change anywhere in the loop propagates to them, and the
    # golden files stay small (the noise makes the logs incompressible).  θ̂(T), the test-set history and
    # the per-sample flags (feedback lost, each fault; sparse) are kept whole.
    keep = np.r_[np.arange(0, STEPS, THIN), STEPS - 1]
    arrays = {k: np.asarray(v, dtype=float)[keep] for k, v in series.items()}
    if res.theta is not None:
        arrays["theta"] = np.asarray(res.theta, dtype=float)
    if res.test_err is not None:
        arrays["test_err"] = np.asarray(res.test_err, dtype=float)
    arrays["lost"] = np.asarray(res.lost, dtype=float)
    for key, val in res.faults.items():
        arrays[f"fault_{key}"] = np.asarray(val, dtype=float)
    return arrays
