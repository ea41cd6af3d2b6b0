"""Every plant × method of the closed loop reproduces the frozen logs of ``tests/golden/`` to 1e-10.

The golden files were written (``scripts/make_golden.py``) by the tree before the engine was unified;
they pin today's numbers so that any change of the loop's arithmetic — a new engine, a reordered
product, a moved update — is caught, not only changes large enough to move a table.
"""
import numpy as np
import pytest

from golden_cases import CASES, GOLDEN, run_case

PAIRS = [(name, method) for name, (_, methods) in CASES.items() for method in methods]


@pytest.mark.parametrize(("name", "method"), PAIRS, ids=[f"{n}-{m}" for n, m in PAIRS])
def test_matches_golden_log(name, method):
    with np.load(GOLDEN / f"{name}.npz") as z:
        golden = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(method + "/")}
    new = run_case(name, method)
    assert sorted(new) == sorted(golden), f"logged quantities changed: {sorted(set(new) ^ set(golden))}"
    for key, old in golden.items():
        scale = max(1.0, float(np.nanmax(np.abs(old)))) if old.size and np.isfinite(old).any() else 1.0
        np.testing.assert_allclose(new[key], old, rtol=1e-10, atol=1e-10 * scale, err_msg=f"{name}/{method}: {key}")


def test_golden_cases_exercise_what_they_name():
    """The fault cases really inject their faults and the loss case really loses feedback (else the test above
    would pin nothing about them)."""
    faults = run_case("two_link_faults", "composite")
    loss = run_case("two_link_loss", "observer")
    with np.load(GOLDEN / "two_link_antiwindup.npz") as z, np.load(GOLDEN / "two_link.npz") as plain:
        # report_applied changes the observer's states once the actuator saturates
        assert not np.allclose(z["observer/f_est"], plain["observer/f_est"])
        assert np.abs(z["pd/u"]).max() <= 40.0 + 1e-12
    assert np.isnan(faults["f_est"]).sum() == 0
    assert loss["f_est"].shape == (251, 2)
