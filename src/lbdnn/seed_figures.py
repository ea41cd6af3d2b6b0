"""Figures across seeds: every claim drawn over the seeds that make it.

For a directory of the sweep engine (``lbdnn run … --seeds N``, ``lbdnn sweep``, the ablation, the outage
study) :func:`seed_figures` writes

- ``seeds.png``/``.pdf``: ‖e‖(t), ‖u‖(t) (UUV: ‖e₁:₃‖, ‖e₄:₆‖) and the test-set function error over time,
  per method, as the **median over the seeds with a band** (the seeds' range; the 10–90 % quantiles
  above 10 seeds) and, up to 5 seeds, each seed as a thin line; one row of panels per group of
  settings other than the method (e.g. per architecture of the ablation);
- ``seeds_metrics.png``/``.pdf``: the final metrics per method and group as box plots with every seed
  as a dot, the paper's single run as a cross where the run is the paper's experiment.

The time series come from ``runs/<key>.npz`` (:func:`compact_trace`), written by the sweep engine beside
each run's record; runs without one (from before they were kept) are left out of ``seeds.png`` only.
:func:`faults_figures` draws the faults driver's directory (one panel per fault).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import methods as method_registry

#: the most samples a trace keeps (every k-th sample of the run).
MAX_SAMPLES = 5000
#: up to this many seeds each is also drawn as a thin line.
FEW = 5


def compact_trace(res) -> dict:
    """The arrays of a run the cross-seed figures need, thinned to at most :data:`MAX_SAMPLES` samples
    (float32): ``t``, ``e`` (x − x_d), ``u``, ``lost``, and ``test_t``/``test_err`` where logged."""
    k = max(1, int(np.ceil(len(res.t) / MAX_SAMPLES)))
    out = {"t": np.asarray(res.t[::k], dtype=np.float64), "e": np.asarray(res.e[::k], dtype=np.float32),
           "u": np.asarray(res.u[::k], dtype=np.float32), "stride": np.array(k)}
    if res.lost is not None:
        out["lost"] = np.asarray(res.lost[::k], dtype=bool)
    if res.test_err is not None:
        out["test_t"] = np.asarray(res.test_t, dtype=np.float64)
        out["test_err"] = np.asarray(res.test_err, dtype=np.float64)
    return out


def load_trace(path, errors=(OSError, ValueError)) -> dict | None:
    """The arrays of the trace ``path`` (a sweep run's ``.npz``), or ``None`` where reading raises one of
    ``errors`` (``()``: let them through)."""
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except errors:
        return None


def norm_panel(label: str, key: str, coords=slice(None), degrees: bool = False):
    """A time panel of :func:`seed_figures`: ``(label, trace → (t, ‖trace[key][:, coords]‖))``, in degrees if asked."""
    def f(tr):
        y = np.linalg.norm(np.asarray(tr[key], dtype=float)[:, coords], axis=1)
        return tr["t"], (np.degrees(y) if degrees else y)
    return label, f


def function_error_panel(label: str):
    """The test-set function error as a time panel of :func:`seed_figures` (``None`` where not logged)."""
    def f(tr):
        return (tr["test_t"], tr["test_err"]) if "test_err" in tr else None
    return label, f


#: the time panels of an experiment that names none of its own (its registry entry's ``seed_panels``).
DEFAULT_PANELS = (norm_panel("‖e‖", "e"), norm_panel("‖u‖", "u"), function_error_panel("test-set f error"))


def _others(paths) -> list:
    """The varying settings' paths other than the method's: what sets a group apart."""
    return [p for p in paths if p != "methods"]


def _facet_label(settings: dict, paths) -> str:
    parts = [f"{p} = {json.dumps(settings[p])}" for p in _others(paths)]
    return ", ".join(parts) or "all runs"


def _facet_values(settings: dict, paths) -> str:
    """A group's settings other than the method as a short tick label: their values, ``5, 10``."""
    parts = [v if isinstance(v, str) else json.dumps(v) for v in (settings[p] for p in _others(paths))]
    return ", ".join(parts) or "all runs"


def _facet_order(settings: dict, paths) -> tuple:
    """A sort key of a group's settings other than the method: numbers by value, the rest by their text."""
    return tuple((0, v, "") if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, 0, json.dumps(v))
                 for v in (settings[p] for p in _others(paths)))


def _facet_names(paths) -> str:
    """What :func:`_facet_values` lists, by name (the last part of each setting's path)."""
    return ", ".join(p.split(".")[-1] for p in _others(paths))


def _method(settings: dict) -> str:
    ms = settings.get("methods")
    return ms[0] if isinstance(ms, (list, tuple)) and len(ms) == 1 else json.dumps(ms)


def _band(ax, t, rows, color, label, lw=1.6):
    a = np.vstack(rows)
    lo, hi = (a.min(axis=0), a.max(axis=0)) if len(rows) <= 10 else np.percentile(a, (10, 90), axis=0)
    ax.fill_between(t, lo, hi, color=color, alpha=0.22, lw=0)
    if len(rows) <= FEW:
        for r in rows:
            ax.plot(t, r, color=color, lw=0.45, alpha=0.55)
    ax.plot(t, np.median(a, axis=0), color=color, lw=lw, label=label)


def seed_figures(agg: dict, out, traces: dict, opts=None, title: str = "", info=None, panels=None) -> list[Path]:
    """``seeds`` and ``seeds_metrics`` figures of an aggregate (:func:`lbdnn.sweep.aggregate`) into ``out``;
    ``traces``: run key → trace (:func:`compact_trace`); ``opts``: :class:`lbdnn.figure_options.FigureOptions`;
    ``title`` heads both figures; ``info``: as for :func:`lbdnn.seed_table.table_md` (the main metrics, their
    labels and the paper's values; without it the first four metrics by key, no paper crosses);
    ``panels(experiment)``: the time panels of ``seeds`` (:func:`norm_panel`, :func:`function_error_panel`; default
    :data:`DEFAULT_PANELS`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .figure_options import DEFAULT, fit_ylim
    from .io import save_figure

    opts = opts or DEFAULT
    order = method_registry.ordered(sorted({_method(g["settings"]) for g in agg["groups"]}))
    groups = sorted(agg["groups"], key=lambda g: order.index(_method(g["settings"])))
    if opts.methods is not None:
        opts.select({_method(g["settings"]): None for g in groups})   # a method not in the folder is an error
        groups = [g for g in groups if _method(g["settings"]) in opts.methods]
    exps = {g.get("experiment") for g in groups}
    exp = exps.pop() if len(exps) == 1 else None
    facets: dict = {}      # the groups of other settings than the method, in the order of their values
    for g in sorted(groups, key=lambda g: _facet_order(g["settings"], agg["varying"])):
        facets.setdefault(_facet_label(g["settings"], agg["varying"]), []).append(g)
    quantities = (panels(exp) if (panels is not None and exp is not None) else ()) or DEFAULT_PANELS
    paths: list[Path] = []

    if any(k in traces for g in groups for k in g["keys"]):
        nrow = len(facets)
        fig, axes = plt.subplots(nrow, len(quantities), figsize=(5.2 * len(quantities), 2.9 * nrow + 1.2),
                                 squeeze=False)
        for i, (flabel, gs) in enumerate(facets.items()):
            for j, (qlabel, fn) in enumerate(quantities):
                ax = axes[i, j]
                ys = []
                for g in gs:
                    m = _method(g["settings"])
                    got = [fn(traces[k]) for k in g["keys"] if k in traces]
                    got = [x for x in got if x is not None]
                    if not got:
                        continue
                    n = min(len(y) for _, y in got)
                    t = got[0][0][:n]
                    w = opts.window(t)
                    rows = [y[:n][w] for _, y in got]
                    ys += rows
                    _band(ax, t[w], rows, method_registry.color(m), f"{method_registry.label(m)} ({len(rows)} seeds)")
                if not ys:
                    ax.text(0.5, 0.5, "not logged for these methods", ha="center", va="center",
                            transform=ax.transAxes, fontsize=9, color="0.4")
                else:
                    fit_ylim(ax, ys, opts.yscale)
                    ax.legend(fontsize=8, loc="upper right", framealpha=0.85)
                if opts.tmin is not None or opts.tmax is not None:
                    ax.set_xlim(opts.tmin, opts.tmax)
                ax.set_ylabel(qlabel)
                ax.grid(alpha=0.3, which="both", lw=0.4)
                if i == nrow - 1:
                    ax.set_xlabel("t (s)")
                if j == 0 and nrow > 1:
                    ax.set_title(flabel, fontsize=9, loc="left")
        n_seeds = max(len(g["seeds"]) for g in groups)
        band = "seeds' range" if n_seeds <= 10 else "10–90 % of the seeds"
        fig.suptitle((title + " — " if title else "") + f"median over the seeds (thick), band = {band}"
                     + (", thin = each seed" if n_seeds <= FEW else ""), fontsize=10)
        fig.tight_layout()
        paths += save_figure(fig, out, "seeds", formats=opts.formats, dpi=opts.dpi)
        plt.close(fig)

    # final metrics: boxes and dots per group, the paper's run as a cross
    keys, labels, paper = info(exp) if (info is not None and exp is not None) else ((), {}, {})
    keys = [k for k in keys if k in agg["metric_keys"]] or list(agg["metric_keys"])[:4]
    keys = [k for k in keys if any(g["metrics"].get(k, {}).get("n") for g in groups)]
    if keys and groups:
        # the groups of other settings along x (tick labels: their values; the settings' names below), each
        # method a box of its colour beside the others: a label per group
        flabels = list(facets)
        methods = method_registry.ordered(sorted({_method(g["settings"]) for g in groups}))
        many = len(flabels) > 1
        width = 0.8 / len(methods) if many else 0.5
        wide = max(len(flabels) if many else len(methods), 1)
        panel_w = min(7.0, max(4.4, 0.45 * (len(methods) if many else 1) * wide + 1.0))
        fits = [c for c in range(1, min(4, len(keys)) + 1) if c * panel_w <= 18.0] or [1]
        rows = lambda c: -(-len(keys) // c)                              # noqa: E731
        ncol = min(fits, key=lambda c: (rows(c), rows(c) * c - len(keys)))   # fewest rows, then fewest gaps
        nrow = rows(ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(panel_w * ncol, 3.6 * nrow + 0.9), squeeze=False)
        # each group's x, and the tick labels, the same in every panel
        xs = [methods.index(_method(g["settings"])) if not many
              else flabels.index(_facet_label(g["settings"], agg["varying"]))
              + (methods.index(_method(g["settings"])) - (len(methods) - 1) / 2) * width for g in groups]
        ticks = ([_facet_values(facets[f][0]["settings"], agg["varying"]) for f in flabels] if many
                 else [method_registry.short(m) for m in methods])
        # turned where they would run into each other (≈ 0.06 in a character at this size)
        turn = 0.06 * max(len(t) for t in ticks) > (panel_w - 0.8) / len(ticks)

        rng = np.random.default_rng(0)
        any_paper = False
        for ax, k in zip(axes.flat, keys):
            drew_paper = False
            for g, x in zip(groups, xs):
                vals = g["metrics"].get(k, {}).get("values") or []
                m = _method(g["settings"])
                if vals:
                    bp = ax.boxplot([vals], positions=[x], widths=0.8 * width, patch_artist=True, showfliers=False,
                                    medianprops={"color": "k"})
                    bp["boxes"][0].set_facecolor(method_registry.color(m) or "0.7")
                    bp["boxes"][0].set_alpha(0.35)
                    ax.scatter(x + rng.uniform(-0.2, 0.2, len(vals)) * width, vals, s=14,
                               color=method_registry.color(m) or "0.3", zorder=3)
                pv = paper.get(m, {}).get(k) if g.get("paper_comparable") else None
                if pv is not None:
                    ax.scatter([x], [pv], marker="x", s=60, color="k", zorder=4,
                               label=None if drew_paper else "paper (single run)")
                    drew_paper = True
            ax.set_xticks(range(len(ticks)))
            ax.set_xticklabels(ticks, fontsize=8, rotation=30 if turn else 0, ha="right" if turn else "center")
            if many:
                ax.set_xlabel(_facet_names(agg["varying"]), fontsize=8)
            ax.set_xlim(-0.6, wide - 0.4)
            ax.set_title(labels.get(k, k), fontsize=10)
            ax.grid(alpha=0.3, axis="y", lw=0.4)
            if drew_paper:
                ax.legend(fontsize=7, loc="best")
                any_paper = True
        for ax in list(axes.flat)[len(keys):]:
            ax.set_visible(False)
        n_seeds = max(len(g["seeds"]) for g in groups)
        fig.suptitle((title + " — " if title else "") + f"final metrics over {n_seeds} seed{'s' * (n_seeds != 1)}: box = quartiles, "
                     "dots = seeds" + (", × = the paper's single run" if any_paper else ""), fontsize=10)
        if many:
            from matplotlib.patches import Patch

            fig.legend([Patch(facecolor=method_registry.color(m) or "0.7", alpha=0.5) for m in methods],
                       [method_registry.label(m) for m in methods], loc="lower center", ncol=len(methods),
                       fontsize=8, frameon=False)
            fig.tight_layout(rect=(0, 0.07, 1, 1))
        else:
            fig.tight_layout()
        paths += save_figure(fig, out, "seeds_metrics", formats=opts.formats, dpi=opts.dpi)
        plt.close(fig)
    return paths


def faults_figures(summary: dict, results: dict, out, opts=None) -> list[Path]:
    """``faults.png``: ‖e‖(t) per method, one panel per fault case; ``faults_metrics.png``: ‖e‖ RMS and
    ‖u‖ RMS of each method under each fault as the ratio to its no-fault run.  ``results``: case → method →
    :class:`~lbdnn.results.SimulationResult` (or ``None``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .figure_options import DEFAULT, fit_ylim
    from .io import save_figure

    opts = opts or DEFAULT
    cases = list(results)
    ncol = 3
    nrow = -(-len(cases) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(16, 3.0 * nrow + 1.0), squeeze=False, sharex=True)
    for ax, case in zip(axes.flat, cases):
        ys = []
        for m, r in opts.select(results[case]).items():
            if r is None:
                continue
            w = opts.window(r.t)
            y = np.degrees(np.linalg.norm(r.e[w], axis=1))
            ys.append(y)
            ax.plot(r.t[w], y, **method_registry.style(m, lw=0.7))
        fit_ylim(ax, ys, opts.yscale)
        desc = summary.get("faults", {}).get(case, {}).get("description", "")
        ax.set_title(f"{case}: {desc}" if len(desc) < 70 else f"{case}: {desc[:67]}…", fontsize=8)
        ax.set_ylabel("‖e‖ (deg)")
        ax.grid(alpha=0.3, which="both", lw=0.4)
    for ax in list(axes.flat)[len(cases):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    h, lab = axes[0, 0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=len(h), fontsize=9, frameon=False)
    fig.suptitle(f"Two-link under injected faults — preset {summary.get('preset')}, seed {summary.get('seed')}",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    paths = save_figure(fig, out, "faults", formats=opts.formats, dpi=opts.dpi)
    plt.close(fig)

    methods = method_registry.ordered(sorted({m for per in summary["methods"].values() for m in per}))
    if opts.methods is not None:
        methods = [m for m in methods if m in opts.methods]
    fig, axes = plt.subplots(1, 2, figsize=(15, 4.6))
    for ax, key, ttl in ((axes[0], "e_rms_deg", "‖e‖ RMS over the steady window"),
                         (axes[1], "u_rms", "‖u‖ RMS over the run")):
        names = [c for c in summary["methods"] if c != "none"]
        width = 0.8 / max(1, len(methods))
        for j, m in enumerate(methods):
            vals = [summary["methods"][c].get(m, {}).get(f"{key}_ratio") for c in names]
            x = np.arange(len(names)) + (j - (len(methods) - 1) / 2) * width
            ax.bar(x, [np.nan if v is None else v for v in vals], width=width, color=method_registry.color(m),
                   label=method_registry.label(m))
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_yscale("log")
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels(names, rotation=25, ha="right", fontsize=8)
        ax.set_ylabel("ratio to the method's no-fault run")
        ax.set_title(ttl, fontsize=10)
        ax.grid(alpha=0.3, axis="y", which="both", lw=0.4)
    axes[0].legend(fontsize=8)
    fig.suptitle("Degradation under each fault (1 = no change; log scale)", fontsize=10)
    fig.tight_layout()
    paths += save_figure(fig, out, "faults_metrics", formats=opts.formats, dpi=opts.dpi)
    plt.close(fig)
    return paths
