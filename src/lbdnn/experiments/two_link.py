"""The two-link comparison: Table I and Figure 1 (paper Section V-A, SPEC §5, §8, §9)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import ExperimentConfig
from ..metrics import fmt_metric, steady_start, two_link_metrics

METRIC_KEYS = ("e_rms_deg", "u_rms", "f_err_traj", "f_err_test")

#: Table I as published (single runs; SPEC §9).  None: N/A.
PAPER_TABLE_I = {
    "tracking": (0.629, 10.100, 0.430, 1.215),
    "composite": (0.308, 7.962, 0.131, 0.260),
    "observer": (0.310, 10.612, 0.204, None),
    "pd": (3.142, 6.642, None, None),
    "mpc": (1.101, 8.275, None, None),
}

LABELS = {"tracking": "Tracking-error-based Lb-DNN", "composite": "Composite Lb-DNN (this paper)",
          "observer": "Observer-based", "pd": "Nonlinear PD", "mpc": "Nonlinear MPC"}
COLORS = {"composite": "tab:blue", "tracking": "tab:orange", "observer": "tab:green", "pd": "tab:red",
          "mpc": "tab:purple"}


def metrics(res, cfg: ExperimentConfig, ctrl) -> dict:
    """Table I columns, plus the excitation verdict of the Lb-DNN methods (``persistently_exciting`` and
    the numbers behind it under ``excitation``; :func:`lbdnn.adaptation.diagnostics.excitation_summary`)."""
    from ..adaptation.diagnostics import excitation_summary

    out = two_link_metrics(res, steady_start(cfg.sim.duration, cfg.metrics.steady_start))
    out.update(excitation_summary(res, ctrl, n=cfg.n))
    return out




def table(cfg: ExperimentConfig, methods: dict, paper: dict | None = PAPER_TABLE_I, *, keys=METRIC_KEYS,
          headers=("‖e‖ RMS (deg)", "‖u‖ RMS (N·m)", "on-traj. f err", "test-set f err"),
          system: str = "Two-link") -> str:
    """Table I layout, our numbers beside the paper's (``paper=None``: our numbers only).

    Also the table of a custom experiment (:mod:`lbdnn.experiments.custom`), with its own ``keys``,
    ``headers`` and ``system`` name and no paper columns.
    """
    ss = steady_start(cfg.sim.duration, cfg.metrics.steady_start)
    cols = [c for h in headers for c in ((h, "paper") if paper is not None else (h,))]
    head = "| Method | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols) + "\n"
    rows = []
    for m in ("tracking", "composite", "observer", "pd", "mpc"):
        if m not in methods:
            continue
        met = methods[m]
        if met.get("diverged"):
            cells = ["diverged"] * len(keys)
        else:
            cells = [fmt_metric(met.get(k)) for k in keys]
        if paper is not None:
            cells = [f"{c} | {fmt_metric(pv)}" for c, pv in zip(cells, paper[m])]
        rows.append(f"| {LABELS[m]} | " + " | ".join(cells) + " |")
    net = cfg.network
    arch = "" if net.architecture == "mlp" else f" {net.architecture}"
    note = (f"\n{system}, preset `{cfg.preset}`, seed {cfg.seed}, {net.hidden_layers}×{net.neurons} "
            f"{net.activation}{arch} network, {cfg.sim.duration:g} s, SNR "
            f"{'off' if not np.isfinite(cfg.sim.effective_snr) else f'{cfg.sim.effective_snr:g} dB'}, "
            f"integrator {cfg.sim.integrator}. ‖e‖ and function errors over [{ss:g}, {cfg.sim.duration:g}] s, "
            f"‖u‖ over the whole run; test-set error over {cfg.metrics.test_count} fixed points at the end.\n")
    if cfg.faults.active:
        note += f"\n**Faults injected:** {cfg.faults.describe()} — not comparable with the paper's fault-free numbers.\n"
    return head + "\n".join(rows) + "\n" + note


def figures(cfg: ExperimentConfig, results: dict, out: Path, *, title: str | None = None, degrees: bool = True,
            u_label: str = "‖u‖ (N·m)", stem: str = "figure1") -> list[Path]:
    """Figure 1: tracking-error and control norms (with a zoomed [10, 20] s inset) and the test-set error.

    The keywords serve a custom experiment: its ``title``, ``‖e‖`` in plant units (``degrees=False``),
    its input's label and the file name ``<stem>.png``/``.pdf``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io import save_figure

    order = ("pd", "mpc", "tracking", "observer", "composite")   # the composite drawn last, on top
    ok = {m: results[m] for m in sorted(results, key=lambda m: order.index(m) if m in order else -1)
          if results[m] is not None}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    zoom = (10.0, 20.0) if cfg.sim.duration > 20 else (0.1 * cfg.sim.duration, 0.2 * cfg.sim.duration)
    for ax, key, ylabel in ((axes[0], "e", "‖e‖ (deg)" if degrees else "‖e‖"), (axes[1], "u", u_label)):
        ins = ax.inset_axes([0.42, 0.56, 0.55, 0.4])
        top, bottom = 0.0, np.inf
        for m, r in ok.items():
            y = np.linalg.norm(r.e if key == "e" else r.u, axis=1)
            if key == "e" and degrees:
                y = np.degrees(y)
            ax.plot(r.t, y, color=COLORS.get(m), lw=0.9, label=LABELS.get(m, m))
            w = (r.t >= zoom[0]) & (r.t <= zoom[1])
            ins.plot(r.t[w], y[w], color=COLORS.get(m), lw=0.8)
            top, bottom = max(top, y.max()), min(bottom, np.percentile(y, 1))
        ax.set_xlabel("t (s)")
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        if ok:   # headroom above the curves for the inset (log scale)
            ax.set_ylim(max(bottom, 1e-12) * 0.5, top * (top / max(bottom, 1e-12)) ** 0.8)
        ins.set_yscale("log")
        ins.text(0.02, 0.04, f"zoom [{zoom[0]:g}, {zoom[1]:g}] s", transform=ins.transAxes, fontsize=7)
        ins.tick_params(labelsize=7)
        ax.indicate_inset_zoom(ins, edgecolor="0.5")
    axes[0].set_title("Tracking error norm")
    axes[1].set_title("Control input norm")
    if ok:
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles[::-1], labels[::-1], loc="lower center", ncol=len(ok), fontsize=8, frameon=False)
    ax = axes[2]
    for m, r in ok.items():
        if r.test_err is not None:
            ax.plot(r.test_t, r.test_err, color=COLORS.get(m), label=LABELS.get(m, m))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("mean ‖f(X_i) − Φ(X_i, θ̂)‖")
    ax.set_title("Test-set function error")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.suptitle(title or f"Two-link manipulator — preset {cfg.preset}, seed {cfg.seed}", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    paths = save_figure(fig, out, stem)
    plt.close(fig)
    from ..adaptation.diagnostics import RANK_FACTOR
    from ..plotting import diagnostics_figure

    paths += diagnostics_figure(results, out, intervals=cfg.sim.feedback_loss, rank_required=RANK_FACTOR * cfg.n,
                                title=(title or f"Two-link manipulator — preset {cfg.preset}, seed {cfg.seed}")
                                + " — identification diagnostics")
    return paths
