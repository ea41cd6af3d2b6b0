"""Tables over seeds: units, the paper's column only for the paper's settings, intervals inside the data's range."""
import dataclasses
import json

import numpy as np
import pytest
from scipy import stats as st

from lbdnn.experiments import preset
from lbdnn.provenance import describe, overrides, paper_comparable
from lbdnn.seed_table import interval, stats
from lbdnn.experiments.sweeps import aggregate, table_md


def test_bootstrap_interval_respects_a_positive_quantity():
    # mean 0.014 over 3 seeds: the Student-t interval of the mean goes below zero
    vals = [0.006, 0.012, 0.024]
    a = np.asarray(vals)
    h = st.t.ppf(0.975, 2) * a.std(ddof=1) / np.sqrt(3)
    assert a.mean() - h < 0
    lo, hi = interval(vals)
    assert min(vals) * (1 - 1e-12) <= lo < a.mean() < hi <= max(vals) * (1 + 1e-12)   # within the data: > 0
    assert interval(vals) == [lo, hi]                       # a fixed generator: the table reproduces
    assert interval([1.0, 2.0]) is None and interval([3.0, 3.0, 3.0]) == [3.0, 3.0]
    s = stats([1.0, 2.0, float("nan"), None, 4.0])
    assert s["n"] == 3 and s["ci_method"] == "bootstrap-percentile" and s["ci95"][0] >= 1.0


def _records(cfg, metrics_by_method, seeds=(0, 1, 2)):
    recs = []
    for m, met in metrics_by_method.items():
        for s in seeds:
            settings = json.loads(json.dumps(dataclasses.replace(cfg, methods=(m,), seed=s).to_dict()))
            recs.append({"key": f"{m}{s}", "method": m, "settings": settings,
                         "metrics": {k: (v + 0.01 * s if isinstance(v, float) else v) for k, v in met.items()}})
    return recs


TWO_LINK = {"composite": {"e_rms_deg": 0.81, "u_rms": 3.26, "f_err_traj": 0.40, "f_err_test": 0.62, "diverged": False},
            "pd": {"e_rms_deg": 4.14, "u_rms": 3.11, "f_err_traj": None, "f_err_test": None, "diverged": False},
            "mpc": {"e_rms_deg": 0.16, "u_rms": 3.77, "f_err_traj": None, "f_err_test": None, "diverged": False,
                    "solve_ms_median": 2.0, "solver_failures": 0}}


def test_seed_table_has_units_the_paper_column_and_no_solver_filler_rows():
    md = table_md(aggregate(_records(preset("two-link"), TWO_LINK)))
    head = md.splitlines()[0]
    assert "‖e‖ RMS (deg)" in head and "‖u‖ RMS (N·m)" in head and "test-set f err (rad/s²)" in head
    assert "e_rms_deg" not in head and head.count("paper") == 4
    rows = {ln.split("|")[1].strip(): ln for ln in md.split("some methods only")[0].splitlines() if ln.startswith("| ")}
    assert "| 0.308 |" in rows["composite"] and "| 1.101 |" in rows["mpc"]        # Table I beside ours
    assert "solve_ms_median" not in head
    solver = md.split("some methods only")[1]
    assert "| mpc |" in solver and "| composite |" not in solver and "| pd |" not in solver
    assert "bootstrap" in md


def test_changed_settings_get_no_paper_column_and_are_named():
    cfg = preset("two-link")
    changed = dataclasses.replace(cfg, gains=dataclasses.replace(cfg.gains, k_f=50.0))
    assert overrides(cfg.to_dict()) == [] and paper_comparable(dataclasses.replace(cfg, seed=7).to_dict())
    assert overrides(changed.to_dict()) == ["gains.k_f = 50.0"]
    assert "`gains.k_f = 50.0`" in describe(changed.to_dict())
    md = table_md(aggregate(_records(changed, {"composite": TWO_LINK["composite"]})))
    assert "paper" not in md.splitlines()[0] and "`gains.k_f = 50.0`" in md


def test_uuv_seed_table_names_rows_with_units():
    met = {"e_pos_rms": 0.15, "e_ang_rms": 0.01, "u_lin_rms": 100.0, "u_ang_rms": 20.0, "f_lin_rms": 1.0,
           "f_ang_rms": 0.5, "e_pos_rms_lost": 0.2, "e_ang_rms_lost": 0.03, "f_lin_rms_lost": 2.0,
           "f_ang_rms_lost": 1.0, "e_pos_max": 0.5, "e_ang_max": 0.1, "diverged": False}
    md = table_md(aggregate(_records(preset("uuv"), {"composite": met})))
    head = md.splitlines()[0]
    assert "RMS linear estimation error norm, feedback denied (m/s²)" in head
    assert "| 0.152 |" in md                                # Table III's composite position error


def test_single_run_table_drops_the_paper_column_when_changed():
    from lbdnn.experiments.two_link import table

    cfg = preset("two-link")
    met = {"composite": TWO_LINK["composite"]}
    assert "paper" in table(cfg, met).splitlines()[0]
    short = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, duration=10.0))
    md = table(short, met)
    assert "paper" not in md.splitlines()[0] and "`sim.duration = 10.0`" in md and "0.308" not in md
