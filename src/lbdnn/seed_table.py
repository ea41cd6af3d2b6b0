"""Tables over seeds (``lbdnn run … --seeds N``, ``lbdnn sweep``): units, the paper's column, intervals.

Each cell is ``mean ± std [low, high]`` over a group's seeds: the sample mean, the sample standard
deviation (ddof 1) and a 95 % **bootstrap percentile interval of the mean** (:func:`interval`,
``scipy.stats.bootstrap``, 9,999 resamples, a fixed generator so the table reproduces).  A percentile
interval lies between the smallest and the largest resampled mean, so it never leaves the range of the
data: a norm, an RMS or a time cannot get a negative bound, as a Student-t interval of few seeds can.

The metrics an experiment defines for every method (``METRIC_KEYS``: ‖e‖, ‖u‖, the function errors) are
the main table, named with their units (``METRIC_LABELS``); "N/A" there means the metric does not apply to
the method (no function estimate for PD and MPC), as in the paper's tables.  Metrics only some methods
report (the MPC solver's solve times and failures) go to a second table with only those groups' rows.  The
paper's single-run value stands beside ours only where the run is the paper's experiment
(:func:`lbdnn.provenance.paper_comparable`).
"""
from __future__ import annotations

import inspect
import json
import math

CONFIDENCE = 0.95
RESAMPLES = 9999
INTERVAL_NOTE = ("mean ± sample std [95 % bootstrap percentile interval of the mean: scipy.stats.bootstrap, "
                 f"{RESAMPLES} resamples, seed 0; none for fewer than 3 seeds]")


def interval(values) -> list[float] | None:
    """95 % bootstrap percentile interval of the mean of ``values`` (``None`` for fewer than 3 values)."""
    import numpy as np
    from scipy.stats import bootstrap

    a = np.asarray(values, dtype=float)
    if a.size < 3:
        return None
    if np.all(a == a[0]):
        return [float(a[0]), float(a[0])]
    rng = {"rng" if "rng" in inspect.signature(bootstrap).parameters else "random_state": np.random.default_rng(0)}
    ci = bootstrap((a,), np.mean, confidence_level=CONFIDENCE, n_resamples=RESAMPLES, method="percentile",
                   vectorized=True, **rng).confidence_interval
    return [float(ci.low), float(ci.high)]


def stats(values) -> dict:
    """n, mean, std (ddof 1) and ``ci95`` (:func:`interval`) over the finite values."""
    import numpy as np

    vals = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
    n = len(vals)
    out = {"n": n, "mean": None, "std": None, "ci95": None, "ci_method": "bootstrap-percentile", "values": vals}
    if n == 0:
        return out
    a = np.asarray(vals)
    out["mean"] = float(a.mean())
    if n > 1:
        out["std"] = float(a.std(ddof=1))
        out["ci95"] = interval(a)
    return out


def fmt(v) -> str:
    if v is None:
        return "N/A"
    a = abs(v)
    return f"{v:.3g}" if (a != 0 and (a < 0.01 or a >= 1e4)) else f"{v:.3f}"


def fmt_stat(s: dict) -> str:
    if s["mean"] is None:
        return "N/A"
    if s["std"] is None:
        return fmt(s["mean"])
    if s.get("ci95") is None:
        return f"{fmt(s['mean'])} ± {fmt(s['std'])}"
    lo, hi = s["ci95"]
    return f"{fmt(s['mean'])} ± {fmt(s['std'])} [{fmt(lo)}, {fmt(hi)}]"


def _experiment(agg) -> str | None:
    exps = {g.get("experiment") for g in agg["groups"]}
    return exps.pop() if len(exps) == 1 else None


def _label(path, value) -> str:
    if path == "methods" and isinstance(value, (list, tuple)) and len(value) == 1:
        return str(value[0])
    return json.dumps(value) if not isinstance(value, str) else value


def table_md(agg: dict, info=None) -> str:
    """The table of an aggregate (:func:`lbdnn.sweep.aggregate`).

    ``info(experiment) -> (METRIC_KEYS, METRIC_LABELS, PAPER)`` names the main metrics, their labels with
    units and the paper's values of the groups' experiment (:func:`lbdnn.experiments.sweeps.experiment_info`);
    without it the table lists the metrics every group reports, by key, with no paper column.
    """
    paths, keys = agg["varying"], agg["metric_keys"]
    exp = _experiment(agg)
    main_keys, labels, paper = info(exp) if (info is not None and exp is not None) else ((), {}, {})
    main = [k for k in main_keys if k in keys] or [k for k in keys if all(k in g["metrics"] and
                                                                           g["metrics"][k]["n"] for g in agg["groups"])]
    extra = [k for k in keys if k not in main]
    with_paper = bool(paper) and any(g.get("paper_comparable") for g in agg["groups"])
    head = ["method" if p == "methods" else p for p in paths] + ["seeds"]
    for k in main:
        head += [labels.get(k, k)] + (["paper"] if with_paper else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g in agg["groups"]:
        cells = [_label(p, g["settings"][p]) for p in paths]
        cells.append(f"{len(g['seeds'])}" + (f" ({g['n_diverged']} diverged)" if g["n_diverged"] else ""))
        ms = g["settings"].get("methods")
        method = ms[0] if isinstance(ms, (list, tuple)) and len(ms) == 1 else None
        for k in main:
            cells.append(fmt_stat(g["metrics"][k]) if k in g["metrics"] else "N/A")
            if with_paper:
                pv = paper.get(method, {}).get(k) if g.get("paper_comparable") else None
                cells.append(fmt(pv) if g.get("paper_comparable") else "—")
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    have = [g for g in agg["groups"] if any(g["metrics"].get(k, {}).get("n") for k in extra)]
    if extra and have:
        head = ["method" if p == "methods" else p for p in paths] + ["seeds"] + extra
        rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for g in have:
            cells = [_label(p, g["settings"][p]) for p in paths] + [str(len(g["seeds"]))]
            cells += [fmt_stat(g["metrics"][k]) if g["metrics"].get(k, {}).get("n") else "—" for k in extra]
            rows.append("| " + " | ".join(cells) + " |")
        text += ("\nMetrics reported by some methods only (solver statistics: times in ms):\n\n"
                 + "\n".join(rows) + "\n")
    note = (f"\nEach cell: {INTERVAL_NOTE}, over the seeds of the group (diverged runs excluded). "
            "N/A: the metric does not apply to the method.")
    if with_paper:
        note += " \"paper\": the paper's single run (Table I two-link, Table III UUV); \"—\": the group's settings differ from the preset."
    elif paper:
        note += " No paper column: the settings differ from the preset in more than seed and methods."
    overrides = sorted({o for g in agg["groups"] for o in (g.get("overrides") or [])})
    if overrides:
        note += " Changed from the preset: " + ", ".join(f"`{o}`" for o in overrides) + "."
    return text + note + "\n"
