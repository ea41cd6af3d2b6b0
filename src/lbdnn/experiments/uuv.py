"""The UUV with intermittent loss of feedback: Table III and Figures 2–3 (paper Section V-B).

Metrics, each an RMS over time of a Euclidean norm, on the true state:

- ``e_pos_rms`` / ``e_ang_rms``: ``‖e_{1:3}‖`` (m) and ``‖e_{4:6}‖`` (rad) over the whole run;
- ``u_lin_rms`` / ``u_ang_rms``: linear (N) and angular (N·m) parts of the body-frame force
  ``τ_b = J(η)ᵀ τ_n``, each logged ``u = τ_n`` converted at the true state;
- ``f_lin_rms`` / ``f_ang_rms``: ``‖f − f_est‖`` split 1:3 / 4:6, where ``f_est`` is
  ``Φ(X, θ̂)`` with feedback, ``Φ(X_d, θ̂)`` without (``f̂`` for the observer-based method), as the
  simulator logs it; ``None`` for methods without a model (PD, MPC);
- ``e_pos_rms_lost`` / ``e_ang_rms_lost``: the tracking metrics over the feedback-denied samples only
  (``None`` when the run has none);
- ``f_lin_rms_lost`` / ``f_ang_rms_lost``: the estimation-error metrics over the feedback-denied samples
  only (there ``f_est = Φ(X_d, θ̂)``, or ``f̂`` for the observer); ``None`` without a model or without loss;
- ``e_pos_max`` / ``e_ang_max``: the peak ``‖e_{1:3}‖`` (m) and ``‖e_{4:6}‖`` (rad) over
  ``[metrics.steady_start, end]`` (the whole run in the presets, ``steady_start = 0``; the outage study
  sets it to the outage start, :mod:`lbdnn.experiments.outage`);
- Lb-DNN methods only: ``persistently_exciting`` and ``excitation`` (the excitation verdict and the
  numbers behind it, :func:`lbdnn.adaptation.diagnostics.excitation_summary`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import methods as method_registry
from ..config import ExperimentConfig
from ..io import save_figure
from ..metrics import fmt_metric, rms_norm
from ..seed_figures import function_error_panel, norm_panel

METRIC_KEYS = ("e_pos_rms", "e_ang_rms", "u_lin_rms", "u_ang_rms", "f_lin_rms", "f_ang_rms",
               "e_pos_rms_lost", "e_ang_rms_lost", "f_lin_rms_lost", "f_ang_rms_lost", "e_pos_max", "e_ang_max")

#: Table III as published (single runs), in METRIC_KEYS order for the first six keys:
#: position error (m), angular error (rad), linear / angular control norm (N, N·m; from a differently
#: scaled model), linear / angular dynamics estimation error.  None: N/A.
PAPER_TABLE_III = {
    "tracking": (0.201, 0.037, 0.069, 0.041, 4.370, 2.058),
    "composite": (0.152, 0.012, 0.065, 0.035, 2.585, 1.408),
    "observer": (0.158, 0.024, 0.126, 0.072, 19.423, 3.021),
    "mpc": (0.254, 0.054, 0.128, 0.036, None, None),
    "pd": (0.186, 0.028, 0.067, 0.032, None, None),
}

#: Table III column order (the paper's).
ORDER = ("tracking", "composite", "observer", "mpc", "pd")

#: Table III column headers (the paper's); another method's header is its short name (:mod:`lbdnn.methods`).
HEADERS = {"tracking": "e-based", "composite": "Composite", "observer": "Observer-based", "mpc": "NMPC", "pd": "NPD"}

ROWS = (
    ("e_pos_rms", "RMS position tracking error norm (m)"),
    ("e_ang_rms", "RMS angular tracking error norm (rad)"),
    ("u_lin_rms", "RMS linear control input norm (N)"),
    ("u_ang_rms", "RMS angular control input norm (N·m)"),
    ("f_lin_rms", "RMS linear dynamics estimation error norm (m/s²)"),
    ("f_ang_rms", "RMS angular dynamics estimation error norm (rad/s²)"),
    ("e_pos_rms_lost", "RMS position error norm, feedback denied (m)"),
    ("e_ang_rms_lost", "RMS angular error norm, feedback denied (rad)"),
    ("f_lin_rms_lost", "RMS linear estimation error norm, feedback denied (m/s²)"),
    ("f_ang_rms_lost", "RMS angular estimation error norm, feedback denied (rad/s²)"),
)

#: each metric's name with its unit, for tables over seeds.
METRIC_LABELS = {**dict(ROWS), "e_pos_max": "peak position error norm (m)", "e_ang_max": "peak angular error norm (rad)"}
#: the paper's value of each (method, metric), for tables over seeds.
PAPER = {m: dict(zip(METRIC_KEYS, v)) for m, v in PAPER_TABLE_III.items()}
#: the time panels of the figures over seeds: position and attitude errors apart.
SEED_PANELS = (norm_panel("‖e₁:₃‖ (m)", "e", slice(0, 3)), norm_panel("‖e₄:₆‖ (rad)", "e", slice(3, 6)),
               function_error_panel("test-set f error (m/s², rad/s²)"))


def body_forces(plant, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``τ_b = J(η_k)ᵀ τ_n,k`` for every logged sample (``(N, 6)``)."""
    out = np.empty_like(np.asarray(u, dtype=float))
    for k in range(len(out)):
        out[k] = plant.body_forces(x[k], u[k])
    return out


def _rms(v: np.ndarray) -> float | None:
    return rms_norm(v) if len(v) else None


def metrics(res, cfg: ExperimentConfig, ctrl) -> dict:
    e = res.e
    tau_b = body_forces(ctrl.plant, res.x, res.u)
    out = {
        "e_pos_rms": rms_norm(e[:, :3]),
        "e_ang_rms": rms_norm(e[:, 3:]),
        "u_lin_rms": rms_norm(tau_b[:, :3]),
        "u_ang_rms": rms_norm(tau_b[:, 3:]),
        "f_lin_rms": None,
        "f_ang_rms": None,
    }
    if res.f_est is not None:
        df = res.f_true - res.f_est
        out["f_lin_rms"] = rms_norm(df[:, :3])
        out["f_ang_rms"] = rms_norm(df[:, 3:])
    lost = np.zeros(len(res.t), dtype=bool) if res.lost is None else np.asarray(res.lost, dtype=bool)
    out["e_pos_rms_lost"] = _rms(e[lost, :3])
    out["e_ang_rms_lost"] = _rms(e[lost, 3:])
    out["f_lin_rms_lost"] = out["f_ang_rms_lost"] = None
    if res.f_est is not None:
        out["f_lin_rms_lost"] = _rms(df[lost, :3])
        out["f_ang_rms_lost"] = _rms(df[lost, 3:])
    start = cfg.metrics.steady_start or 0.0
    w = np.asarray(res.t) >= start - 1e-9
    if not w.any():
        w[:] = True
    out["e_pos_max"] = float(np.linalg.norm(e[w, :3], axis=1).max())
    out["e_ang_max"] = float(np.linalg.norm(e[w, 3:], axis=1).max())
    from ..adaptation.diagnostics import excitation_summary

    out.update(excitation_summary(res, ctrl, n=cfg.n))
    return out




def table(cfg: ExperimentConfig, methods: dict) -> str:
    """Table III layout (metrics as rows, methods as columns), each of our numbers beside the paper's."""
    from ..provenance import describe, paper_comparable

    with_paper = paper_comparable(cfg.to_dict())     # a changed run is not the paper's experiment
    cols = method_registry.ordered(methods, first=ORDER)
    head = "| | " + " | ".join(f"{HEADERS.get(m) or method_registry.short(m)}" + (" | paper" if with_paper else "") for m in cols) + " |\n"
    head += "|---|" + ("---|---|" if with_paper else "---|") * len(cols) + "\n"
    rows = []
    for i, (key, label) in enumerate(ROWS):
        cells = []
        for m in cols:
            met = methods[m]
            ours = ("diverged" if met.get("diverged") else "failed" if met.get("failed") else fmt_metric(met.get(key)))
            paper = PAPER_TABLE_III.get(m)
            p = "—" if (paper is None or i >= len(paper)) else fmt_metric(paper[i])
            cells.append(f"{ours} | {p}" if with_paper else ours)
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    snr = cfg.sim.effective_snr
    lost = sum(b - a for a, b in cfg.sim.feedback_loss)
    note = (f"\nUUV, {describe(cfg.to_dict())}, seed {cfg.seed}, {cfg.network.hidden_layers}×{cfg.network.neurons} "
            f"{cfg.network.activation} network, {cfg.sim.duration:g} s, SNR "
            f"{'off' if not np.isfinite(snr) else f'{snr:g} dB'}, integrator {cfg.sim.integrator}, "
            f"feedback denied on {len(cfg.sim.feedback_loss)} intervals ({lost:g} s in all). All RMS values over the "
            "whole run except the last four rows (feedback-denied samples only; not in the paper). "
            "Control norms are of the body-frame force τ_b = Jᵀ τ_n on the correct physical model; the paper's "
            "control-effort numbers come from a differently scaled model (docs/uuv.md), so compare effort "
            "between methods, not with the paper's absolute values. Dynamics estimation errors use "
            "Φ(X, θ̂) with feedback and Φ(X_d, θ̂) without (f̂ for the observer-based method).\n")
    if cfg.faults.active:
        note += f"\n**Faults injected:** {cfg.faults.describe()} — not comparable with the paper's fault-free numbers.\n"
    return head + "\n".join(rows) + "\n" + note


def figures(cfg: ExperimentConfig, results: dict, out: Path, opts=None) -> list[Path]:
    """Figure 2 (tracking-error norms), Figure 3 (dynamics-estimation error and control norms, each beside
    its own zoom on [0, 0.2] s), a 3D view of the trajectories and the identification diagnostics;
    feedback-denied intervals grey in every time plot.  ``opts``: :class:`lbdnn.figure_options.FigureOptions`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..figure_options import DEFAULT, fit_ylim, shade
    from ..plants import UUV

    opts = opts or DEFAULT
    ok = {m: r for m, r in opts.select(results).items() if r is not None}
    order = method_registry.ordered(ok, first=ORDER)
    intervals = [iv for iv in cfg.sim.feedback_loss]
    T = cfg.sim.duration
    title = f"UUV — preset {cfg.preset}, seed {cfg.seed}"
    paths: list[Path] = []

    def style(m, lw):
        return method_registry.style(m, lw=lw)

    # ---- Figure 2: tracking-error norms ------------------------------------------------------
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.4), sharex=True)
    for ax, sl, ylabel in ((axes[0], slice(0, 3), "‖e₁:₃‖ (m)"), (axes[1], slice(3, 6), "‖e₄:₆‖ (rad)")):
        shade(ax, intervals, label=ax is axes[0])
        ys = []
        for m in order:
            r = ok[m]
            w = opts.window(r.t)
            y = np.linalg.norm(r.e[w, sl], axis=1)
            ys.append(y)
            ax.plot(r.t[w], y, **style(m, 0.9))
        ax.set_ylabel(ylabel)
        fit_ylim(ax, ys, opts.yscale)
        opts.xlim(ax, T)
        ax.grid(alpha=0.3, which="both", lw=0.4)
    axes[0].set_title("Linear tracking error norm", fontsize=10)
    axes[1].set_title("Angular tracking error norm", fontsize=10)
    axes[1].set_xlabel("t (s)")
    fig.suptitle(title + " (grey: feedback denied)", fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    if ok:
        fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8, frameon=False,
                   handlelength=3)
    paths += save_figure(fig, out, "figure2", formats=opts.formats, dpi=opts.dpi)
    plt.close(fig)

    # ---- Figure 3: estimation-error norms (left), control norms (right), each beside its zoom -------------
    plant = UUV()   # the plant the runs used (its parameters are not settings)
    tau = {m: body_forces(plant, r.x, r.u) for m, r in ok.items()}
    ferr = {m: r.f_true - r.f_est for m, r in ok.items() if r.f_est is not None}
    zoom = (0.0, min(0.2, T))
    fig = plt.figure(figsize=(16, 7.6))
    gs = fig.add_gridspec(2, 4, width_ratios=(3.2, 1, 3.2, 1), hspace=0.3, wspace=0.32, left=0.05, right=0.99,
                          top=0.9, bottom=0.13)
    panels = (
        (0, 0, ferr, slice(0, 3), "‖f − Φ‖ linear (m/s²)", "Linear dynamics estimation error norm"),
        (1, 0, ferr, slice(3, 6), "‖f − Φ‖ angular (rad/s²)", "Angular dynamics estimation error norm"),
        (0, 2, tau, slice(0, 3), "‖τ_b,1:3‖ (N)", "Linear control input norm (body frame)"),
        (1, 2, tau, slice(3, 6), "‖τ_b,4:6‖ (N·m)", "Angular control input norm (body frame)"),
    )
    first = None
    for row, col, data, sl, ylabel, ttl in panels:
        ax = fig.add_subplot(gs[row, col])
        ins = fig.add_subplot(gs[row, col + 1])
        first = first or ax
        shade(ax, intervals, label=True)
        ys, zs = [], []
        for m in order:
            if m not in data:
                continue
            r = ok[m]
            y = np.linalg.norm(data[m][:, sl], axis=1)
            w = opts.window(r.t)
            ys.append(y[w])
            # PD is drawn thin and on top: its curve would otherwise vanish under the others
            ax.plot(r.t[w], y[w], **{**style(m, 0.6), **({"zorder": 2.6, "lw": 0.5} if m == "pd" else {})})
            z = (r.t >= zoom[0]) & (r.t <= zoom[1] + 1e-9)
            zs.append(y[z])
            ins.plot(r.t[z], y[z], **{**style(m, 0.9), **({"zorder": 2.6} if m == "pd" else {})})
        ax.set_ylabel(ylabel)
        fit_ylim(ax, ys, opts.yscale)
        opts.xlim(ax, T)
        ax.set_title(ttl, fontsize=10)
        ax.grid(alpha=0.3, which="both", lw=0.4)
        fit_ylim(ins, zs, opts.yscale)
        ins.set_xlim(*zoom)
        ins.set_title(f"zoom [{zoom[0]:g}, {zoom[1]:g}] s", fontsize=9)
        ins.tick_params(labelsize=8, which="both")
        ins.grid(alpha=0.3, which="both", lw=0.4)
        if row == 1:
            ax.set_xlabel("t (s)")
            ins.set_xlabel("t (s)")
    if ok:
        h, lab = first.get_legend_handles_labels()
        for m in order:                      # methods without an estimate (PD, MPC) are in the control panels only
            if m not in ferr:
                h.append(plt.Line2D([], [], **style(m, 1.2)))
                lab.append(method_registry.label(m) + " (no estimate of f)")
        fig.legend(h, lab, loc="lower center", ncol=min(len(h), 4), fontsize=9, frameon=False, handlelength=3)
    fig.suptitle(title + " — estimation error: Φ(X, θ̂) with feedback, Φ(X_d, θ̂) without (f̂ for the observer); "
                 "grey: feedback denied", fontsize=10)
    paths += save_figure(fig, out, "figure3", formats=opts.formats, dpi=opts.dpi)
    plt.close(fig)

    # ---- 3D trajectories ------------------------------------------------------------------------
    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    ref = next(iter(ok.values()), None)
    for m in reversed(order):   # mplot3d ignores zorder: the last drawn is on top
        r = ok[m]
        ax.plot(r.x[:, 0], r.x[:, 1], r.x[:, 2], color=method_registry.color(m), lw=0.8, label=method_registry.label(m))
    if ref is not None:
        lost = np.zeros(len(ref.t), bool) if ref.lost is None else np.asarray(ref.lost, bool)
        xr = ref.x_ref
        seg = np.where(lost[:, None], xr[:, :3], np.nan)          # the reference where feedback was denied
        ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color="0.45", lw=5, alpha=0.45, solid_capstyle="butt",
                label="feedback denied (along x_d)")
        ax.plot(xr[:, 0], xr[:, 1], xr[:, 2], color="k", ls=(0, (3, 2)), lw=1.3, label="reference x_d")  # last: on top
        ax.scatter(*ref.x[0, :3], color="k", marker="o", s=18, label="start x(0)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title + ": reference and trajectories", fontsize=9)
    if ok:
        h, lab = ax.get_legend_handles_labels()
        ax.legend(h[::-1], lab[::-1], fontsize=7, loc="upper left")
    fig.tight_layout()
    paths += save_figure(fig, out, "trajectory3d", formats=opts.formats, dpi=opts.dpi)
    plt.close(fig)

    # ---- identification diagnostics (Lb-DNN methods) --------------------------------------------
    from ..adaptation.diagnostics import RANK_FACTOR
    from ..plotting import diagnostics_figure

    paths += diagnostics_figure(results, out, intervals=intervals, rank_required=RANK_FACTOR * cfg.n,
                                title=title + " — identification diagnostics (grey: feedback denied)", opts=opts)
    return paths
