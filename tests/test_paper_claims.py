"""The paper's two-link claims that hold on correct physics, over five seeds (SPEC §9; issue 2).

Slow (full 100 s runs, paper preset): still part of ``make test``.
"""
import dataclasses
from concurrent.futures import ProcessPoolExecutor

import pytest

from lbdnn.experiments import preset
from lbdnn.experiments.runner import prepare, run_method


def _seed_metrics(seed):
    cfg = dataclasses.replace(preset("two-link", "paper"), seed=seed)
    ctx = prepare(cfg)
    return {m: run_method(cfg, m, context=ctx)[1] for m in ("composite", "tracking", "pd")}


@pytest.mark.slow
def test_composite_beats_tracking_on_paper_preset_across_seeds():
    with ProcessPoolExecutor(max_workers=2) as ex:
        runs = list(ex.map(_seed_metrics, range(5)))
    wins_e = sum(r["composite"]["e_rms_deg"] < r["tracking"]["e_rms_deg"] for r in runs)
    wins_f = sum(r["composite"]["f_err_test"] < r["tracking"]["f_err_test"] for r in runs)
    assert wins_e >= 4, runs
    assert wins_f >= 4, runs
    for r in runs:
        assert not r["composite"]["diverged"]
        assert r["composite"]["u_rms"] <= 1.2 * r["tracking"]["u_rms"], r
        assert r["pd"]["e_rms_deg"] >= 3.0 * r["composite"]["e_rms_deg"], r
