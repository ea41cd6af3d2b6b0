"""Figures shared by the experiments: the identification diagnostics of the Lb-DNN methods.

Each experiment draws its own figures (``figures(cfg, results, out)`` in its registry entry,
:mod:`lbdnn.experiments.registry`); ``lbdnn plot DIR`` redraws a saved run's figures
(:func:`lbdnn.experiments.redraw.redraw`).
"""
from __future__ import annotations

from pathlib import Path

from .adaptation.diagnostics import DEFAULT_REL_THRESHOLD, LOW_RANK_RESOLUTION
from .methods import color as method_color


def held(t, y):
    """``(t, y)`` at the samples where ``y`` changes, and the last one: what ``step(where="post")`` draws of a
    value held between windows, with a vertex per window instead of one per sample (NaN runs count as equal)."""
    import numpy as np

    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if y.size < 3:
        return t, y
    same = (y[1:] == y[:-1]) | (np.isnan(y[1:]) & np.isnan(y[:-1]))
    keep = np.concatenate(([True], ~same))
    keep[-1] = True
    return t[keep], y[keep]


def diagnostics_figure(results: dict, out, title: str = "", intervals=(), stem: str = "diagnostics",
                       rank_required: float | None = None, opts=None) -> list[Path]:
    """``<stem>.png``/``.pdf``: the identification diagnostics of the Lb-DNN methods against time.

    Panels: λ_min(Γ), λ_max(Γ) (once per window, held: Lanczos estimates, or exact where the monitor
    computed them exactly) with the per-step certified bound ū ≥ λ_max(Γ) (older logs: their per-step ‖Γ‖
    estimate); the
    forgetting factor β(t); ‖θ̂‖; the windowed excitation ``∫_window Φ'ᵀΦ' dt`` — its λ_max and
    λ_min/λ_max (log, left) and the number of excited directions (right, with the rank the PE verdict
    requires).  Drawn from the logged ``result.diagnostics``, so ``lbdnn plot DIR`` redraws it.
    Returns ``[]`` when no result carries the diagnostics (no Lb-DNN method, or diagnostics off).

    λ_min/λ_max of W is only resolved down to the eigensolver's rounding, ≈ p·ε (p parameters, ε the
    machine epsilon): smaller values are rounding noise, drawn on that floor inside a hatched band
    marked "not resolved", never as numbers.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .figure_options import DEFAULT, shade
    from .io import save_figure

    opts = opts or DEFAULT
    ok = {m: r for m, r in results.items() if (opts.methods is None or m in opts.methods)
          and r is not None and "theta_norm" in (r.diagnostics or {})}
    if not ok:
        return []
    fig, axes = plt.subplots(2, 3, figsize=(16, 8), sharex=True)
    (a_g, a_b, a_t), (a_e, a_l, a_r) = axes
    for ax in axes.flat:
        shade(ax, intervals, label=ax is a_b)
    p = max(int(np.size(r.theta)) if r.theta is not None else 1 for r in ok.values())
    # below it λ_min/λ_max of W is not resolved: the monitor's resolution at its default threshold (it logs
    # 0 there), or rounding
    tiny = max(10.0 * p * np.finfo(float).eps, LOW_RANK_RESOLUTION * DEFAULT_REL_THRESHOLD)
    for m, r in ok.items():
        d, t, c = r.diagnostics, r.t, method_color(m)
        # (logs written before the measured λ(Γ) had names of their own call them gamma_min/gamma_max)
        lo_g, hi_g = d.get("lambda_min_gamma", d.get("gamma_min")), d.get("lambda_max_gamma", d.get("gamma_max"))
        if lo_g is not None and hi_g is not None:
            a_g.step(*held(t, hi_g), where="post", color=c, lw=1.2, label=f"{m}: λ_max(Γ), per window")
            a_g.step(*held(t, lo_g), where="post", color=c, lw=1.2, ls="--", label=f"{m}: λ_min(Γ), per window")
        if "lambda_max_gamma_ub" in d:
            # on top, in black: where ū is tight it lies on the window's λ_max line
            a_g.plot(t, d["lambda_max_gamma_ub"], color="k", lw=1.0, ls=":", zorder=3,
                     label=f"{m}: ū ≥ λ_max(Γ), certified, per step")
        elif "gamma_norm" in d:           # (logs written before: a per-step power estimate of ‖Γ‖)
            a_g.plot(t, d["gamma_norm"], color="k", lw=0.6, alpha=0.6, ls=":", label=f"{m}: ‖Γ‖ estimate, per step")
        if "beta" in d:
            a_b.plot(t, d["beta"], color=c, lw=0.9, label=m)
        a_t.plot(t, d["theta_norm"], color=c, lw=0.9, label=m)
        if "excitation_max" in d:
            hi = np.asarray(d["excitation_max"], dtype=float)
            lo = np.asarray(d["excitation_min"], dtype=float)
            with np.errstate(invalid="ignore", divide="ignore"):
                rel = np.clip(np.where(hi > 0, lo / hi, np.nan), tiny, None)
            a_e.step(*held(t, hi), where="post", color=c, lw=1.0, label=m)
            a_l.step(*held(t, rel), where="post", color=c, lw=1.0, label=m)
            a_r.step(*held(t, d["excitation_rank"]), where="post", color=c, lw=1.2, label=m)
    if rank_required is not None:
        a_r.axhline(rank_required, color="k", lw=0.8, ls="-.", label=f"verdict needs > {rank_required:g} in every window")
    panels = ((a_g, "eigenvalues of Γ", "Least-squares gain Γ", True),
              (a_b, "β (1/s)", "Forgetting factor β = β0 (1 − ū/κ0), ū ≥ ‖Γ‖ certified", False),
              (a_t, "‖θ̂‖", "Weight norm ‖θ̂‖", False),
              (a_e, "λ_max(W)", "Window information W = ∫_window Φ'ᵀΦ' dt: λ_max", True),
              (a_l, "λ_min(W) / λ_max(W)", "Full-rank excitation level λ_min/λ_max", True),
              (a_r, "count", "Excited directions: eigenvalues of W > threshold·λ_max", False))
    for ax, ylabel, ttl, logy in panels:
        ax.set_ylabel(ylabel)
        ax.set_title(ttl, fontsize=9)
        if logy and any(np.any(np.isfinite(y) & (y > 0)) for y in
                        (np.asarray(ln.get_ydata(), dtype=float) for ln in ax.get_lines())):
            ax.set_yscale("log")          # (a run shorter than one window has nothing to put on a log axis)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best", framealpha=0.85)
        ax.grid(alpha=0.3, lw=0.4, which="both")
    if a_l.get_yscale() == "log":
        lo_lim, hi_lim = a_l.get_ylim()
        a_l.set_ylim(tiny / 3, max(hi_lim, tiny * 10))
        a_l.axhspan(tiny / 3, tiny, facecolor="none", edgecolor="0.6", hatch="///", lw=0, zorder=0)
        if all(np.nanmax(np.asarray(ln.get_ydata(), dtype=float), initial=0) <= tiny for ln in a_l.get_lines()):
            a_l.set_title("λ_min/λ_max of W: below resolution in every window\n(some direction of θ̂ is never "
                          "excited)", fontsize=9)
        a_l.text(0.01, 0.02, f"not resolved: below {tiny:.0e} (the monitor's resolution)", transform=a_l.transAxes,
                 fontsize=8, va="bottom", bbox={"fc": "white", "ec": "none", "alpha": 0.85, "pad": 1})
    a_r.set_ylim(bottom=0)
    for ax in axes.flat:
        ax.tick_params(labelsize=8)
        if opts.tmin is not None or opts.tmax is not None:
            t_end = max(float(r.t[-1]) for r in ok.values())
            opts.xlim(ax, t_end)
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(title, fontsize=10)
    # fixed margins (those tight_layout chose for the two-link): tight_layout costs a whole extra draw
    fig.subplots_adjust(left=0.05, right=0.99, top=0.92, bottom=0.07, wspace=0.25, hspace=0.19)
    paths = save_figure(fig, out, stem, formats=opts.formats, dpi=opts.dpi)
    plt.close(fig)
    return paths
