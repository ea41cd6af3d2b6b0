"""How long can feedback be lost?  ``lbdnn run outage [--methods …] [--seed N] [--seeds N] --out DIR``.

On the UUV (paper preset by default) with no other loss intervals, feedback is lost once, on
``[t0, t0 + L)``, for every outage length ``L`` of a grid, and every method is run on each.  The
criterion: the position tracking error ``‖e_{1:3}‖`` stays below ``bound`` from the outage start to the
end of the run — during the outage and during the recovery window after it (the run lasts
``t0 + max(L) + recovery``, so every outage is followed by at least ``recovery`` seconds with feedback;
shorter outages by more, which can only make the criterion stricter, never looser).  For each method
the result is the longest grid length ``L`` for which it and every shorter grid length pass.

Defaults (docs/diagnostics.md explains them): ``t0 = 10 s`` (all methods have converged from the
initial 2.6 m error by then), grid 0, 0.25, 0.5, 1, 1.5, 2, 3, 4, 6 s, ``recovery = 5 s``,
``bound = 0.25 m`` (1/8 of the helix radius of 2 m, fixed before any outage run was made, not tuned).
All methods share the seed, θ̂(0) and noise; with ``--seeds N`` the peak per (method, L) is the worst
over the seeds.

Runs go through the sweep engine (:func:`lbdnn.sweep.run_sweep`): parallel (``--workers``, ``--dask``)
and resumable (finished runs are kept in ``DIR/runs/``).  Written: ``DIR/metrics.json``,
``DIR/table.md`` and ``DIR/outage.png``/``.pdf`` (peak position error against outage length per method,
the bound drawn).  The grid, ``t0``, ``recovery`` and ``bound`` are parameters of :func:`run_outage`.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from .. import methods as method_registry
from ..errors import SettingsError

DEFAULT_LENGTHS = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)
DEFAULT_METHODS = ("composite", "tracking", "observer", "pd")
DEFAULT_T0 = 10.0
DEFAULT_RECOVERY = 5.0
DEFAULT_BOUND = 0.25

def outage_configs(base, lengths=DEFAULT_LENGTHS, t0: float = DEFAULT_T0, recovery: float = DEFAULT_RECOVERY,
                   duration: float | None = None, seeds=(0,)) -> list:
    """``[(L, seed, cfg)]``: ``base`` (a UUV config) with one loss interval ``[t0, t0 + L)`` (none for L = 0)."""
    lengths = sorted({float(v) for v in lengths})
    if not lengths or lengths[0] < 0 or not all(math.isfinite(v) for v in lengths):
        raise SettingsError("lengths", f"must be a non-empty list of finite outage lengths ≥ 0 s, got {lengths}")
    if not (math.isfinite(t0) and t0 > 0):
        raise SettingsError("t0", f"must be > 0 s (the loop must run with feedback first), got {t0}")
    if not (math.isfinite(recovery) and recovery > 0):
        raise SettingsError("recovery", f"must be > 0 s, got {recovery}")
    need = t0 + lengths[-1] + recovery
    if duration is None:
        duration = need
    if duration < need - 1e-9:
        raise SettingsError("--duration", f"must be ≥ t0 + max(L) + recovery = {t0:g} + {lengths[-1]:g} + "
                            f"{recovery:g} = {need:g} s, got {duration:g}")
    out = []
    for seed in seeds:
        for L in lengths:
            loss = ((t0, t0 + L),) if L > 0 else ()
            cfg = dataclasses.replace(
                base, seed=int(seed),
                sim=dataclasses.replace(base.sim, duration=float(duration), feedback_loss=loss),
                metrics=dataclasses.replace(base.metrics, steady_start=float(t0)))
            out.append((L, int(seed), cfg))
    return out


def _length_of(settings: dict) -> float:
    loss = settings["sim"]["feedback_loss"]
    return 0.0 if not loss else float(loss[0][1] - loss[0][0])


def summarize(records, methods, lengths, bound: float, t0: float, recovery: float) -> dict:
    """Per method and length: the worst peak ``‖e_{1:3}‖`` over the seeds; the longest passing outage."""
    lengths = sorted({float(v) for v in lengths})
    peaks: dict = {m: {L: None for L in lengths} for m in methods}
    diverged: dict = {m: [] for m in methods}
    seeds = set()
    for rec in records:
        m = rec["method"]
        if m not in peaks:
            continue
        L = min(lengths, key=lambda v: abs(v - _length_of(rec["settings"])))
        seeds.add(rec["settings"]["seed"])
        met = rec["metrics"]
        v = met.get("e_pos_max")
        if met.get("diverged") or v is None:
            diverged[m].append(L)
            v = math.inf
        prev = peaks[m][L]
        peaks[m][L] = v if prev is None else max(prev, v)
    result = {}
    for m in methods:
        longest, complete = None, True
        for L in lengths:
            v = peaks[m][L]
            if v is None:
                complete = False
                break
            if not v < bound:
                break
            longest = L
        all_pass = longest == lengths[-1]
        result[m] = {"peak_e_pos": {f"{L:g}": (None if peaks[m][L] is None or not math.isfinite(peaks[m][L])
                                               else peaks[m][L]) for L in lengths},
                     "diverged_at": sorted(set(diverged[m])), "max_outage_s": longest,
                     "passes_whole_grid": bool(all_pass), "complete": complete}
    return {"bound_m": bound, "t0_s": t0, "recovery_s": recovery, "lengths_s": lengths,
            "seeds": sorted(seeds), "methods": result}


def table_md(summary: dict, cfg) -> str:
    lengths = summary["lengths_s"]
    bound = summary["bound_m"]
    head = "| Method | " + " | ".join(f"L = {L:g} s" for L in lengths) + " | longest outage within bound |\n"
    head += "|---|" + "---|" * (len(lengths) + 1) + "\n"
    rows = []
    for m, r in summary["methods"].items():
        cells = []
        for L in lengths:
            v = r["peak_e_pos"][f"{L:g}"]
            if L in r["diverged_at"]:
                cells.append("diverged")
            elif v is None:
                cells.append("—")
            else:
                cells.append(f"{v:.3f}" + ("" if v < bound else " ✗"))
        if not r["complete"]:
            best = "incomplete"
        elif r["max_outage_s"] is None:
            best = "none (fails at L = 0)"
        elif r["passes_whole_grid"]:
            best = f"≥ {r['max_outage_s']:g} s (whole grid)"
        else:
            best = f"{r['max_outage_s']:g} s"
        rows.append(f"| {method_registry.label(m)} | " + " | ".join(cells) + f" | {best} |")
    seeds = summary["seeds"]
    snr = cfg.sim.effective_snr
    note = (f"\nPeak position tracking error ‖e₁:₃‖ (m) from the outage start t0 = {summary['t0_s']:g} s to the end of "
            f"the run ({cfg.sim.duration:g} s: at least {summary['recovery_s']:g} s of recovery after the longest "
            f"outage), feedback lost once on [t0, t0 + L). ✗: at or above the bound {bound:g} m. "
            f"UUV, preset `{cfg.preset}`, {cfg.network.hidden_layers}×{cfg.network.neurons} network, SNR "
            f"{'off' if not math.isfinite(snr) else f'{snr:g} dB'}, integrator {cfg.sim.integrator}, "
            f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"
            f"{' (worst over the seeds)' if len(seeds) > 1 else ''}. Longest outage: the largest grid L for "
            "which it and every shorter grid length stay within the bound.\n")
    return head + "\n".join(rows) + "\n" + note


def figure(summary: dict, out, cfg) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ..io import save_figure

    lengths = summary["lengths_s"]
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    for m, r in summary["methods"].items():
        y = [r["peak_e_pos"][f"{L:g}"] for L in lengths]
        y = [np.nan if v is None else v for v in y]
        ax.plot(lengths, y, "o-", color=method_registry.color(m), lw=1.2, ms=4, label=method_registry.label(m))
        for L in r["diverged_at"]:
            ax.plot([L], [summary["bound_m"]], "x", color=method_registry.color(m), ms=9)
    ax.axhline(summary["bound_m"], color="k", ls="--", lw=1, label=f"bound {summary['bound_m']:g} m")
    ax.set_yscale("log")
    ax.set_xlabel("outage length L (s)")
    ax.set_ylabel("peak ‖e₁:₃‖ over [t0, end] (m)")
    ax.set_title(f"UUV, feedback lost on [{summary['t0_s']:g}, {summary['t0_s']:g} + L) s — preset {cfg.preset}, "
                 f"seed{'s' if len(summary['seeds']) > 1 else ''} {', '.join(map(str, summary['seeds']))}", fontsize=9)
    ax.grid(alpha=0.3, which="both", lw=0.4)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths = save_figure(fig, out, "outage")
    plt.close(fig)
    return paths


def run_outage(out, base=None, methods=DEFAULT_METHODS, lengths=DEFAULT_LENGTHS, t0: float = DEFAULT_T0,
               recovery: float = DEFAULT_RECOVERY, bound: float = DEFAULT_BOUND, duration: float | None = None,
               seeds=(0,), workers: int | None = None, dask: str | None = None, progress: bool = True,
               echo=print) -> dict:
    """Run the outage study into ``out``; returns ``{"summary": ..., "sweep": <run_sweep summary>}``."""
    from .._version import __version__
    from ..io import atomic_write_json, atomic_write_text
    from .registry import check, preset
    from .sweeps import run_sweep, runs_from_config

    if not (math.isfinite(bound) and bound > 0):
        raise SettingsError("bound", f"must be > 0 m, got {bound}")
    base = preset("uuv", "paper") if base is None else base
    if base.experiment != "uuv":
        raise SettingsError("experiment", f"the outage study runs on the UUV, got {base.experiment!r}")
    base = check(dataclasses.replace(base, methods=tuple(methods)))
    plan = outage_configs(base, lengths, t0, recovery, duration, seeds)
    lengths = sorted({L for L, _, _ in plan})
    runs = [r for _, _, cfg in plan for r in runs_from_config(cfg)]
    cfg0 = plan[-1][2]
    out = Path(out)
    state = {}

    def report(records, out_dir):
        summary = summarize(records, base.methods, lengths, bound, t0, recovery)
        summary.update({"experiment": "outage", "lbdnn_version": __version__, "preset": base.preset,
                        "duration_s": cfg0.sim.duration, "runs_done": len(records), "runs_expected": len(runs),
                        "config": cfg0.to_dict()})
        text = table_md(summary, cfg0)
        if len(records) < len(runs):
            text += f"\n**Incomplete:** {len(records)} of {len(runs)} runs done; rerun to finish.\n"
        atomic_write_text(Path(out_dir) / "table.md", text)
        figure(summary, out_dir, cfg0)
        atomic_write_json(Path(out_dir) / "metrics.json", summary)
        state["summary"] = summary
        return summary

    sweep = run_sweep(runs, out, workers=workers, dask=dask, progress=progress, echo=echo, report=report)
    return {"summary": state["summary"], "sweep": sweep}
