"""The two-link comparison: Table I and Figure 1 (paper Section V-A)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import methods as method_registry
from ..config import ExperimentConfig
from ..metrics import fmt_metric, steady_start, two_link_metrics
from ..seed_figures import norm_panel, function_error_panel

METRIC_KEYS = ("e_rms_deg", "u_rms", "f_err_traj", "f_err_test")

#: Table I as published (single runs).  None: N/A.
PAPER_TABLE_I = {
    "tracking": (0.629, 10.100, 0.430, 1.215),
    "composite": (0.308, 7.962, 0.131, 0.260),
    "observer": (0.310, 10.612, 0.204, None),
    "pd": (3.142, 6.642, None, None),
    "mpc": (1.101, 8.275, None, None),
}

#: each metric's name with its unit, for tables over seeds.
METRIC_LABELS = {"e_rms_deg": "‖e‖ RMS (deg)", "u_rms": "‖u‖ RMS (N·m)", "f_err_traj": "on-traj. f err (rad/s²)",
                 "f_err_test": "test-set f err (rad/s²)"}
#: the paper's value of each (method, metric), for tables over seeds.
PAPER = {m: dict(zip(METRIC_KEYS, v)) for m, v in PAPER_TABLE_I.items()}

#: the time panels of the figures over seeds.
SEED_PANELS = (norm_panel("‖e‖ (deg)", "e", degrees=True), norm_panel("‖u‖ (N·m)", "u"),
               function_error_panel("test-set f error (rad/s²)"))

#: Table I row order (the paper's); other methods follow in registry order.
ORDER = ("tracking", "composite", "observer", "pd", "mpc")


def metrics(res, cfg: ExperimentConfig, ctrl) -> dict:
    """Table I columns, plus the excitation verdict of the Lb-DNN methods (``persistently_exciting`` and
    the numbers behind it under ``excitation``; :func:`lbdnn.adaptation.diagnostics.excitation_summary`)."""
    from ..adaptation.diagnostics import excitation_summary

    out = two_link_metrics(res, steady_start(cfg.sim.duration, cfg.metrics.steady_start))
    out.update(excitation_summary(res, ctrl, n=cfg.n))
    return out




def table(cfg: ExperimentConfig, methods: dict, paper: dict | None = PAPER_TABLE_I, *, keys=METRIC_KEYS,
          headers=("‖e‖ RMS (deg)", "‖u‖ RMS (N·m)", "on-traj. f err", "test-set f err"),
          system: str = "Two-link", integrator: str | None = None, base: ExperimentConfig | None = None) -> str:
    """Table I layout, our numbers beside the paper's (``paper=None``, or settings changed from the preset
    in more than seed and methods: our numbers only, the changes named in the footer).

    Also the table of a custom experiment (:mod:`lbdnn.experiments.custom`), with its own ``keys``,
    ``headers`` and ``system`` name and no paper columns, and of a plant registered with its own presets
    (``base``: the preset the run started from, to name what it changed; default the built-in preset of
    ``cfg.experiment``); ``integrator`` names an engine that replaced ``sim.integrator`` (the Panda's MuJoCo truth).
    """
    from ..provenance import describe, paper_comparable

    base_settings = None if base is None else base.to_dict()
    if paper is not None and not paper_comparable(cfg.to_dict(), base_settings):
        paper = None                                 # a changed run is not the paper's experiment
    ss = steady_start(cfg.sim.duration, cfg.metrics.steady_start)
    cols = [c for h in headers for c in ((h, "paper") if paper is not None else (h,))]
    head = "| Method | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols) + "\n"
    rows = []
    for m in method_registry.ordered(methods, first=ORDER):
        met = methods[m]
        if met.get("diverged") or met.get("failed"):
            cells = ["diverged" if met.get("diverged") else "failed"] * len(keys)
        else:
            cells = [fmt_metric(met.get(k)) for k in keys]
        if paper is not None:
            published = paper.get(m)
            cells = [f"{c} | {'—' if published is None else fmt_metric(pv)}"
                     for c, pv in zip(cells, published or [None] * len(cells))]
        rows.append(f"| {method_registry.label(m)} | " + " | ".join(cells) + " |")
    net = cfg.network
    arch = "" if net.architecture == "mlp" else f" {net.architecture}"
    note = (f"\n{system}, {describe(cfg.to_dict(), base_settings)}, seed {cfg.seed}, {net.hidden_layers}×{net.neurons} "
            f"{net.activation}{arch} network, {cfg.sim.duration:g} s, SNR "
            f"{'off' if not np.isfinite(cfg.sim.effective_snr) else f'{cfg.sim.effective_snr:g} dB'}, "
            f"integrator {integrator or cfg.sim.integrator}. ‖e‖ and function errors over [{ss:g}, {cfg.sim.duration:g}] s, "
            f"‖u‖ over the whole run; test-set error over {cfg.metrics.test_count} fixed points at the end.\n")
    if cfg.faults.active:
        note += f"\n**Faults injected:** {cfg.faults.describe()} — not comparable with the paper's fault-free numbers.\n"
    return head + "\n".join(rows) + "\n" + note


def figures(cfg: ExperimentConfig, results: dict, out: Path, *, title: str | None = None, degrees: bool = True,
            u_label: str = "‖u‖ (N·m)", f_unit: str = "rad/s²", stem: str = "figure1", opts=None) -> list[Path]:
    """Figure 1 and the identification diagnostics.

    Figure 1, two rows: (a) ‖e‖(t), (b) ‖u‖(t) over the run, (c) the test-set function error; (d) ‖e‖ and
    (e) ‖u‖ zoomed on [10, 20] s — ‖u‖ as one strip per method, so that each method's chattering is seen
    apart (the mean |Δ‖u‖| per control period is written in each strip) — and (f) ‖u‖ over the first
    second, where the start-up peaks differ.  Feedback-denied intervals are shaded grey.  The keywords
    serve a custom experiment: its ``title``, ``‖e‖`` in plant units (``degrees=False``), its input's and
    function's units and the file name ``<stem>.png``/``.pdf``; ``opts`` (:class:`lbdnn.figure_options.FigureOptions`)
    selects methods, the y scale, a time window, formats and dpi.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from ..figure_options import DEFAULT, SMALLEST_RANGE, fit_ylim, shade
    from ..io import save_figure

    opts = opts or DEFAULT
    results = opts.select(results)
    # in z-order: the paper's method drawn last, on top
    ok = {m: results[m] for m in sorted(results, key=lambda m: method_registry.style(m)["zorder"])
          if results[m] is not None}
    T = cfg.sim.duration
    intervals = cfg.sim.feedback_loss
    zoom = (10.0, 20.0) if T > 20 else (0.1 * T, 0.2 * T)
    start = (0.0, min(1.0, 0.1 * T))
    e_unit = "deg" if degrees else "plant units"
    u_name = u_label.split(" (")[0]
    u_unit = u_label[len(u_name):].strip()

    style = method_registry.style

    norms = {}
    for m, r in ok.items():
        e = np.linalg.norm(r.e, axis=1)
        norms[m] = (np.degrees(e) if degrees else e, np.linalg.norm(r.u, axis=1))

    fig = plt.figure(figsize=(16, 8.6))
    outer = fig.add_gridspec(2, 3, hspace=0.34, wspace=0.26, left=0.05, right=0.99, top=0.92, bottom=0.11)
    a_e, a_u, a_f = (fig.add_subplot(outer[0, i]) for i in range(3))
    a_ez = fig.add_subplot(outer[1, 0])
    strips = outer[1, 1].subgridspec(max(1, len(ok)), 1, hspace=0.08)
    a_us = [fig.add_subplot(strips[i]) for i in range(max(1, len(ok)))]
    a_start = fig.add_subplot(outer[1, 2])

    for ax, j, ylabel, ttl in ((a_e, 0, f"‖e‖ ({e_unit})", "(a) Tracking error norm"),
                               (a_u, 1, u_label, f"(b) Control input norm {u_name}")):
        shade(ax, intervals, label=ax is a_e)
        for m, r in ok.items():
            w = opts.window(r.t)
            ax.plot(r.t[w], norms[m][j][w], lw=0.8, **style(m))
        fit_ylim(ax, [norms[m][j][opts.window(ok[m].t)] for m in ok], opts.yscale)
        opts.xlim(ax, T)
        ax.axvspan(*zoom, fill=False, ec="0.35", lw=0.8, ls=":", zorder=3)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(ttl + f" (dotted box: the zoom [{zoom[0]:g}, {zoom[1]:g}] s below)", fontsize=9)
        ax.grid(alpha=0.3, which="both", lw=0.4)

    # (d) ‖e‖ zoomed: the observer dashed over the composite law
    shade(a_ez, [iv for iv in intervals if iv[1] > zoom[0] and iv[0] < zoom[1]])
    for m, r in ok.items():
        w = (r.t >= zoom[0]) & (r.t <= zoom[1])
        a_ez.plot(r.t[w], norms[m][0][w], lw=1.0, **style(m))
    fit_ylim(a_ez, [norms[m][0][(ok[m].t >= zoom[0]) & (ok[m].t <= zoom[1])] for m in ok], opts.yscale)
    a_ez.set_xlim(*zoom)
    a_ez.set_xlabel("t (s)")
    a_ez.set_ylabel(f"‖e‖ ({e_unit})")
    a_ez.set_title(f"(d) Tracking error norm, zoom [{zoom[0]:g}, {zoom[1]:g}] s", fontsize=9)
    a_ez.grid(alpha=0.3, which="both", lw=0.4)

    # (e) ‖u‖ zoomed, one strip per method (same y axis), the chattering measured
    top = max([np.max(norms[m][1][(ok[m].t >= zoom[0]) & (ok[m].t <= zoom[1])], initial=0.0) for m in ok] or [1.0])
    top = top if top > SMALLEST_RANGE else 1.0     # (none: a run shorter than the zoom, or ‖u‖ ≈ 0)
    for ax, m in zip(a_us, reversed(list(ok))):
        r = ok[m]
        w = (r.t >= zoom[0]) & (r.t <= zoom[1])
        shade(ax, [iv for iv in intervals if iv[1] > zoom[0] and iv[0] < zoom[1]])
        un = norms[m][1][w]
        ax.plot(r.t[w], un, color=method_registry.color(m), lw=0.6)
        ax.set_xlim(*zoom)
        ax.set_ylim(0, 1.45 * top)             # room for the label above the curve
        chatter = (f"{float(np.mean(np.abs(np.diff(un)))):.3g} {u_unit.strip('()')}" if len(un) > 1
                   else "— (fewer than two samples in the zoom)")
        ax.text(0.005, 0.93, f"{method_registry.label(m)}: mean |Δ{u_name}| per step {chatter}",
                transform=ax.transAxes, fontsize=7, va="top", color=method_registry.color(m),
                bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1})
        ax.tick_params(labelsize=7)
        # no label at a strip's top edge, where the strip above has its 0
        ax.yaxis.set_major_locator(MaxNLocator(nbins=3, prune="upper"))
        ax.grid(alpha=0.3, lw=0.4)
        if ax is not a_us[-1]:
            ax.tick_params(labelbottom=False)
    a_us[0].set_title(f"(e) {u_name} {u_unit}, zoom [{zoom[0]:g}, {zoom[1]:g}] s, one strip per method "
                      "(same y axis)", fontsize=9)
    a_us[-1].set_xlabel("t (s)")

    # (f) start-up: ‖u‖ over the first second
    for m, r in ok.items():
        w = r.t <= start[1]
        a_start.plot(r.t[w], norms[m][1][w], lw=1.0, **style(m))
    a_start.set_xlim(*start)
    fit_ylim(a_start, [norms[m][1][ok[m].t <= start[1]] for m in ok], opts.yscale)
    a_start.set_xlabel("t (s)")
    a_start.set_ylabel(u_label)
    peaks = ", ".join(f"{method_registry.short(m)} {norms[m][1].max():.3g}" for m in reversed(list(ok)))
    a_start.set_title(f"(f) {u_name} at start-up [{start[0]:g}, {start[1]:g}] s", fontsize=9)
    a_start.text(0.98, 0.97, f"peaks {u_unit.strip('()')}: {peaks}", transform=a_start.transAxes, ha="right",
                 va="top", fontsize=7, wrap=True, bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1})
    a_start.grid(alpha=0.3, which="both", lw=0.4)

    # (c) test-set function error (log: the start-up spike does not flatten the rest)
    shade(a_f, intervals)
    tests = [(m, r) for m, r in ok.items() if r.test_err is not None]
    for m, r in tests:
        w = opts.window(r.test_t)
        a_f.plot(r.test_t[w], r.test_err[w], lw=1.0, **style(m))
    if tests:
        fit_ylim(a_f, [r.test_err[opts.window(r.test_t)] for _, r in tests], opts.yscale)
        a_f.text(0.98, 0.97, "final: " + ", ".join(f"{method_registry.short(m)} {r.test_err[-1]:.3g}" for m, r in tests),
                 transform=a_f.transAxes, ha="right", va="top", fontsize=7,
                 bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1})
    else:
        a_f.text(0.5, 0.5, "no Lb-DNN method in this run", ha="center", transform=a_f.transAxes)
    opts.xlim(a_f, T)
    a_f.set_xlabel("t (s)")
    a_f.set_ylabel(f"mean_i ‖f(X_i) − Φ(X_i, θ̂)‖ ({f_unit})")
    a_f.set_title(f"(c) Test-set function error ({cfg.metrics.test_count} fixed points)", fontsize=9)
    a_f.grid(alpha=0.3, which="both", lw=0.4)

    if ok:
        handles, labels = a_e.get_legend_handles_labels()
        fig.legend(handles[::-1], labels[::-1], loc="lower center", ncol=len(handles), fontsize=9, frameon=False,
                   handlelength=3)
    head = title or f"Two-link manipulator — preset {cfg.preset}, seed {cfg.seed}"
    fig.suptitle(head + (" (grey: feedback denied)" if intervals else ""), fontsize=11)
    paths = save_figure(fig, out, stem, formats=opts.formats, dpi=opts.dpi)
    plt.close(fig)
    from ..adaptation.diagnostics import RANK_FACTOR
    from ..plotting import diagnostics_figure

    paths += diagnostics_figure(results, out, intervals=intervals, rank_required=RANK_FACTOR * cfg.n,
                                title=head + " — identification diagnostics", opts=opts)
    return paths
