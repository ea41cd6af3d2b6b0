"""``lbdnn plot DIR``: redraw the figures of any folder lbdnn writes, without rerunning anything.

What the folder holds decides what is drawn:

- a run of ``lbdnn run two-link|uuv|FILE.toml`` (``metrics.json`` with the settings, ``<method>.npz``):
  the experiment's own figures (Figure 1, or Figures 2, 3 and the 3-D view; the diagnostics);
- a folder of ``<method>.npz`` logs without ``metrics.json`` (a fault case of ``lbdnn run faults``): the
  same figures, the settings read from the logs;
- a folder of the sweep engine (``sweep.json``, ``runs/``: ``--seeds N``, ``lbdnn sweep``, ``lbdnn run
  ablation``, ``lbdnn run outage``): the cross-seed figures ``seeds`` and ``seeds_metrics``
  (:mod:`lbdnn.seed_figures`), plus ``ablation.png`` or ``outage.png`` for those studies;
- the folder of ``lbdnn run faults``: every fault case's figures in its sub-folder, ``faults`` and
  ``faults_metrics``.

Options: ``--methods a,b`` (only these), ``--yscale log|linear``, ``--tmin/--tmax`` (s), ``--format
png,pdf,svg``, ``--dpi N``, ``--out DIR2`` (default: the folder itself).  A missing folder, or one lbdnn
did not write, is an error saying so (exit 2).
"""
from __future__ import annotations

import argparse
import json
import zipfile
import zlib
from pathlib import Path

from .errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="DIR", help="a folder lbdnn wrote (a run, --seeds, sweep, ablation, "
                                                       "outage, faults or one of its fault cases)")
    parser.add_argument("--out", default=None, help="write the figures here instead of DIR")
    parser.add_argument("--methods", default=None, help="comma-separated: draw only these methods")
    parser.add_argument("--yscale", choices=["log", "linear"], default="log", help="y axes of the time plots")
    parser.add_argument("--tmin", type=float, default=None, help="left end of the time axes (s)")
    parser.add_argument("--tmax", type=float, default=None, help="right end of the time axes (s)")
    parser.add_argument("--format", default="png,pdf", help="comma-separated file formats: png, pdf, svg")
    parser.add_argument("--dpi", type=int, default=150, help="resolution of raster formats")


def options_from_args(args):
    from .figure_options import FigureOptions

    methods = None if args.methods is None else tuple(m.strip() for m in args.methods.split(",") if m.strip())
    return FigureOptions(methods=methods, yscale=args.yscale, tmin=args.tmin, tmax=args.tmax,
                         formats=tuple(f.strip() for f in args.format.split(",") if f.strip()), dpi=args.dpi)


#: what a truncated, corrupted or foreign .npz raises from numpy's loader
_NPZ_ERRORS = (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, zlib.error)


def _read_json(path: Path) -> dict:
    from .limits import check_file_size

    check_file_size(path, "results file")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:   # ValueError: invalid JSON or not UTF-8
        raise InputError(f"{path}: cannot read: {type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: not a file lbdnn wrote")
    return data


def _load_logs(run_dir: Path, methods) -> dict:
    from .results import SimulationResult

    results = {}
    for method in methods:
        log = run_dir / f"{method}.npz"
        from .limits import check_file_size

        check_file_size(log, "log")
        try:
            results[method] = SimulationResult.from_npz(log) if log.is_file() else None
        except _NPZ_ERRORS as exc:
            raise InputError(f"{log}: cannot read the log (truncated or not an lbdnn log?): "
                             f"{type(exc).__name__}: {exc}") from None
    return results


def load_run(run_dir):
    """``(cfg, results)`` of a saved run: settings from ``metrics.json`` (or, without it, from the logs'
    own provenance), logs from ``<method>.npz``.  A method without a log (it diverged) maps to ``None``."""
    from .config import from_saved_dict
    from .results import SimulationResult

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"no such folder: {run_dir}")
    meta = run_dir / "metrics.json"
    if meta.is_file():
        summary = _read_json(meta)
        if "config" not in summary:
            raise InputError(f"{meta}: not the metrics.json of a single run of `lbdnn run`")
        cfg = from_saved_dict(summary)
        return cfg, _load_logs(run_dir, cfg.methods)
    logs = sorted(run_dir.glob("*.npz"))
    if not logs:
        raise InputError(f"{run_dir} holds neither metrics.json nor <method>.npz logs: not a folder lbdnn wrote")
    try:
        first = SimulationResult.from_npz(logs[0])
    except _NPZ_ERRORS as exc:
        raise InputError(f"{logs[0]}: cannot read the log (truncated or not an lbdnn log?): "
                         f"{type(exc).__name__}: {exc}") from None
    if not first.settings:
        raise InputError(f"{logs[0]} records no settings (written before lbdnn saved them): cannot redraw")
    cfg = from_saved_dict(first.settings)
    import dataclasses

    cfg = dataclasses.replace(cfg, methods=tuple(p.stem for p in logs))
    return cfg, _load_logs(run_dir, cfg.methods)


def _single(run_dir, out, opts) -> list[Path]:
    from .experiments.runner import experiment_module

    cfg, results = load_run(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    return list(experiment_module(cfg.experiment).figures(cfg, results, out, opts=opts) or [])


def _sweep(run_dir: Path, out: Path, opts) -> list[Path]:
    from .seed_figures import load_trace, seed_figures
    from .sweep import aggregate, read_record

    records = [rec for p in sorted((run_dir / "runs").glob("*.json")) if (rec := read_record(p)) is not None]
    if not records:
        raise InputError(f"{run_dir}/runs holds no finished run: nothing to draw")
    agg = aggregate(records)
    traces = {}
    for rec in records:
        tr = load_trace(run_dir / "runs" / f"{rec['key']}.npz")
        if tr is not None:
            traces[rec["key"]] = tr
    meta = _read_json(run_dir / "metrics.json") if (run_dir / "metrics.json").is_file() else {}
    out.mkdir(parents=True, exist_ok=True)
    title = {"outage": "UUV outage study", }.get(meta.get("experiment"), "")
    if "ablation" in meta:
        title = "Table II ablation, two-link"
    paths = seed_figures(agg, out, traces, opts, title=title)
    if "ablation" in meta and meta["ablation"]:
        from .sweep_ablation import ablation_figure

        paths.append(ablation_figure(meta["ablation"], out))
    if meta.get("experiment") == "outage":
        from .config import from_saved_dict
        from .experiments.outage import figure

        paths += figure(meta, out, from_saved_dict(meta["config"]))
    return paths


def _faults(run_dir: Path, out: Path, summary: dict, opts) -> list[Path]:
    from .seed_figures import faults_figures

    paths, results = [], {}
    for case in summary.get("faults", {}):
        sub = run_dir / case
        if not sub.is_dir():
            continue
        paths += _single(sub, out / case, opts)
        results[case] = load_run(sub)[1]
    out.mkdir(parents=True, exist_ok=True)
    return paths + faults_figures(summary, results, out, opts)


def redraw(run_dir, out=None, opts=None) -> list[Path]:
    """Redraw the figures of the folder ``run_dir`` into ``out`` (default ``run_dir``); returns their paths."""
    from .figure_options import DEFAULT

    opts = opts or DEFAULT
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise InputError(f"no such folder: {run_dir}")
    if not run_dir.is_dir():
        raise InputError(f"{run_dir} is a file; give the folder lbdnn wrote")
    from .folder_lock import locked_folder

    with locked_folder(out or run_dir) as out:   # checked and held: no run writes there meanwhile
        if (run_dir / "sweep.json").is_file() and (run_dir / "runs").is_dir():
            return _sweep(run_dir, out, opts)
        meta = run_dir / "metrics.json"
        if meta.is_file():
            summary = _read_json(meta)
            if summary.get("experiment") == "faults":
                return _faults(run_dir, out, summary, opts)
        return _single(run_dir, out, opts)


def run(args) -> int:
    paths = redraw(args.run_dir, args.out, options_from_args(args))
    for p in paths:
        print(p)
    return 0


# ----------------------------------------------------------------------------- diagnostics figure

#: colours of the methods in the diagnostics figure (the experiments' palette).
_DIAG_COLORS = {"composite": "tab:blue", "tracking": "tab:orange"}


def diagnostics_figure(results: dict, out, title: str = "", intervals=(), stem: str = "diagnostics",
                       rank_required: float | None = None, opts=None) -> list[Path]:
    """``<stem>.png``/``.pdf``: the identification diagnostics of the Lb-DNN methods against time.

    Panels: exact λ_min(Γ), λ_max(Γ) (once per window, held) with the per-step ‖Γ‖ estimate; the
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
    tiny = 10.0 * p * np.finfo(float).eps          # below it, λ_min/λ_max of W is rounding, not excitation
    for m, r in ok.items():
        d, t, c = r.diagnostics, r.t, _DIAG_COLORS.get(m)
        if "gamma_min" in d:
            a_g.step(t, d["gamma_max"], where="post", color=c, lw=1.2, label=f"{m}: λ_max(Γ), exact per window")
            a_g.step(t, d["gamma_min"], where="post", color=c, lw=1.2, ls="--", label=f"{m}: λ_min(Γ), exact per window")
        if "gamma_norm" in d:
            a_g.plot(t, d["gamma_norm"], color="k", lw=0.6, alpha=0.6, ls=":", label=f"{m}: ‖Γ‖ estimate, per step")
        if "beta" in d:
            a_b.plot(t, d["beta"], color=c, lw=0.9, label=m)
        a_t.plot(t, d["theta_norm"], color=c, lw=0.9, label=m)
        if "excitation_max" in d:
            hi = np.asarray(d["excitation_max"], dtype=float)
            lo = np.asarray(d["excitation_min"], dtype=float)
            with np.errstate(invalid="ignore", divide="ignore"):
                rel = np.clip(np.where(hi > 0, lo / hi, np.nan), tiny, None)
            a_e.step(t, hi, where="post", color=c, lw=1.0, label=m)
            a_l.step(t, rel, where="post", color=c, lw=1.0, label=m)
            a_r.step(t, d["excitation_rank"], where="post", color=c, lw=1.2, label=m)
    if rank_required is not None:
        a_r.axhline(rank_required, color="k", lw=0.8, ls="-.", label=f"verdict needs > {rank_required:g} in every window")
    panels = ((a_g, "eigenvalues of Γ", "Least-squares gain Γ", True),
              (a_b, "β (1/s)", "Forgetting factor β = β0 (1 − ‖Γ‖/κ0)", False),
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
        a_l.text(0.01, 0.02, f"not resolved: below ≈ 10·p·ε = {tiny:.1g} (rounding)", transform=a_l.transAxes,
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
    fig.tight_layout()
    paths = save_figure(fig, out, stem, formats=opts.formats, dpi=opts.dpi)
    plt.close(fig)
    return paths
