"""Every plant × method of the closed loop reproduces the frozen logs of ``tests/golden/`` to 1e-10.

The golden files were written (``scripts/make_golden.py``) by the tree before the engine was unified;
they pin today's numbers so that any change of the loop's arithmetic — a new engine, a reordered
product, a moved update — is caught, not only changes large enough to move a table.
"""
import numpy as np
import pytest

from golden_cases import CASES, GOLDEN, STEPS, run_case

PAIRS = [(name, method) for name, (_, methods) in CASES.items() for method in methods]
#: logged quantities renamed since the golden files were written (new name → the file's), same numbers:
#: the diagnostics' measured λ(Γ) have names of their own, apart from the bounds gains.gamma_min/max.
RENAMED = {"diag_lambda_min_gamma": "diag_gamma_min", "diag_lambda_max_gamma": "diag_gamma_max",
           "diag_lambda_min_gamma_lb": "diag_gamma_min_lb"}
#: logged quantities replaced since (new name → the file's): the per-step power-iteration estimate of ‖Γ‖, a
#: lower bound of λ_max(Γ) that cost a sixth of the Γ pass, gave way to the certificate ū ≥ λ_max(Γ) the step
#: keeps anyway (docs/diagnostics.md): the new value must lie above the old and close to it.
REPLACED = {"diag_lambda_max_gamma_ub": "diag_gamma_norm"}


@pytest.mark.parametrize(("name", "method"), PAIRS, ids=[f"{n}-{m}" for n, m in PAIRS])
def test_matches_golden_log(name, method):
    golden = _golden(name, method)
    new = {RENAMED.get(k, REPLACED.get(k, k)): v for k, v in run_case(name, method).items()}
    assert sorted(new) == sorted(golden), f"logged quantities changed: {sorted(set(new) ^ set(golden))}"
    for key, old in golden.items():
        if key in REPLACED.values():
            _check_bound(new[key], old, f"{name}/{method}: {key}")
            continue
        if key in ESTIMATED:
            _check_estimate(key, new[key], old, f"{name}/{method}: {key}")
            continue
        scale = max(1.0, float(np.nanmax(np.abs(old)))) if old.size and np.isfinite(old).any() else 1.0
        np.testing.assert_allclose(new[key], old, rtol=1e-10, atol=1e-10 * scale, err_msg=f"{name}/{method}: {key}")

#: the diagnostics' λ(Γ) per window were exact eigenvalues when the golden files were written; they are
#: Lanczos estimates now (docs/diagnostics.md), checked against those exact values: Ritz values lie inside
#: the spectrum (λ_min from above, λ_max from below) and close to its ends.
ESTIMATED = {"diag_gamma_min": (+1, 2e-2), "diag_gamma_max": (-1, 1e-3)}


def _check_estimate(key, new, exact, msg):
    side, rel = ESTIMATED[key]
    ok = np.isfinite(exact)
    assert np.array_equal(ok, np.isfinite(new)), msg
    dev = side * (new[ok] - exact[ok]) / exact[ok]          # ≥ 0: on the spectrum's inside
    assert dev.min() >= -1e-9 and dev.max() <= rel, f"{msg}: relative deviation in [{dev.min():.2e}, {dev.max():.2e}]"


def _check_bound(bound, estimate, msg):
    """``bound`` (ū) above ``estimate`` (a lower bound of the same λ_max(Γ)) at every logged step, and within
    :data:`BOUND_SLACK` of it (relative)."""
    ok = np.isfinite(estimate)
    assert np.array_equal(ok, np.isfinite(bound)), msg
    gap = (bound[ok] - estimate[ok]) / estimate[ok]
    assert gap.min() >= -1e-12 and gap.max() <= BOUND_SLACK, f"{msg}: ū/estimate − 1 in [{gap.min():.2e}, {gap.max():.2e}]"


#: how far above the old per-step estimate the certificate ū may lie (relative)
BOUND_SLACK = 1e-2


def _golden(name, method):
    with np.load(GOLDEN / f"{name}.npz") as z:
        return {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(method + "/")}


def test_golden_cases_exercise_what_they_name():
    """Each case really contains what it is named after (else the test above would pin nothing about it)."""
    t = np.arange(STEPS) * 0.01
    loss = _golden("two_link_loss", "observer")
    assert np.array_equal(loss["lost"].astype(bool), (t >= 4.0) & (t < 6.0))
    faults = _golden("two_link_faults", "composite")
    for flag in ("dropout", "spike", "stuck", "saturated", "rate_limited"):
        assert faults[f"fault_{flag}"].sum() > 0, flag
    drift = _golden("two_link_drift", "pd")
    assert drift["fault_drift_factor"].max() == pytest.approx(1.5)
    plain, windup = _golden("two_link", "observer"), _golden("two_link_antiwindup", "observer")
    assert windup["fault_saturated"].sum() > 0
    assert not np.allclose(windup["f_est"], plain["f_est"])   # report_applied moved the observer's states
    assert np.abs(_golden("two_link_antiwindup", "pd")["u"]).max() <= 40.0 + 1e-12
    assert _golden("uuv", "composite")["lost"].sum() == 100
    assert _golden("two_link_resnet", "composite")["theta"].size != _golden("two_link", "composite")["theta"].size
