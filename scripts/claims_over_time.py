"""The claims-over-time study: do Table I's two-link rankings hold after the paper's 100 s?

    .venv/bin/python scripts/claims_over_time.py --out results/claims_over_time

Part 1 (``long``): composite vs tracking-error law, 1000 s two-link runs, seeds 0–4, presets
``paper`` and ``published``; ‖e‖ RMS (deg) per 100 s window and the test-set error at 100 s and 1000 s.
Part 2 (``sweep``): the composite law at 1000 s, paper preset, α3 ∈ {≈0, 5, 20} × k_f ∈ {10, 20, 50},
seeds 0–2 (α3 must be > 0 — the semi-implicit θ̂ step divides by Δt α3 — so α3 = 1e-6 stands for 0).

Every run uses lbdnn's simulator (its default, compiled engine) with the experiment's own plant,
reference, θ̂(0), noise and test points (:func:`lbdnn.experiments.runner.prepare`).  Nothing is tuned:
the presets' gains except the two swept ones.  Writes ``OUT/claims_over_time.json`` (every number),
``OUT/claims_over_time.png``/``.pdf`` (‖e‖ per window, median and range over the seeds) and
``OUT/alpha3_kf.png``/``.pdf`` (the sweep's early/late tracking and test-set error).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from lbdnn.experiments import preset
from lbdnn.experiments import common
from lbdnn.experiments.runner import prepare, sim_options
from lbdnn.io import atomic_write_json, save_figure
from lbdnn.simulator import simulate
from lbdnn.metrics import rms_norm

WINDOW = 100.0
ALPHA3_ZERO = 1e-6


def configure(name: str, seed: int, duration: float, method: str, **gains):
    cfg = preset("two-link", name)
    sim = dataclasses.replace(cfg.sim, duration=duration,
                              feedback_loss=tuple((a, min(b, duration)) for a, b in cfg.sim.feedback_loss if a < duration))
    cfg = dataclasses.replace(cfg, seed=seed, methods=(method,), sim=sim,
                              gains=dataclasses.replace(cfg.gains, **gains))
    cfg.validate()
    return cfg


def one_run(cfg) -> dict:
    """Simulate ``cfg``'s single method; the per-window numbers."""
    (method,) = cfg.methods
    ctx = prepare(cfg)
    ctrl = common.build_controller(cfg, method, ctx["plant"], ctx["reference"], network=ctx["network"],
                                   theta0=ctx["theta0"])
    ctrl.excitation = None     # the excitation monitor only observes (5x the loop's cost); the law is unchanged
    t0 = time.perf_counter()
    res = simulate(ctx["plant"], ctrl, ctx["reference"], cfg.x0, cfg.xd0, sim_options(cfg, ctx["plant"], ctx["reference"]),
                   noise=ctx["noise"], test_points=ctx["test_points"])
    wall = time.perf_counter() - t0
    # windows: the paper's steady window [50, 100] s, then [100, 200], …, [T − 100, T]
    edges = [(50.0, WINDOW)] + [(a, a + WINDOW) for a in np.arange(WINDOW, cfg.sim.duration - 1e-9, WINDOW)]
    e_win, f_win = [], []
    for a, b in edges:
        w = (res.t >= a - 1e-9) & (res.t < b - 1e-9)
        e_win.append(float(np.degrees(rms_norm(res.e[w]))))
        f_win.append(rms_norm(res.f_true[w] - res.f_est[w]))
    test_t, test_err = np.asarray(res.test_t), np.asarray(res.test_err)
    at100 = float(test_err[np.argmin(np.abs(test_t - 100.0))])
    return {"method": method, "seed": cfg.seed, "preset": cfg.preset, "alpha3": cfg.gains.alpha3,
            "k_f": cfg.gains.k_f, "windows_s": [list(map(float, w)) for w in edges],
            "e_rms_deg_window": e_win, "f_err_traj_window": f_win,
            "e_rms_deg_50_100": e_win[0],
            "f_err_test_100": at100, "f_err_test_end": float(test_err[-1]), "u_rms": rms_norm(res.u),
            "wall_s": round(wall, 3)}


def _band(ax, x, rows, color, label):
    a = np.asarray(rows)
    ax.fill_between(x, a.min(axis=0), a.max(axis=0), color=color, alpha=0.2, lw=0)
    for row in a:
        ax.plot(x, row, color=color, lw=0.5, alpha=0.6)
    ax.plot(x, np.median(a, axis=0), "o-", color=color, lw=1.8, ms=4, label=label)


def figure_long(runs, out: Path, seeds) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"composite": "tab:blue", "tracking": "tab:orange"}
    labels = {"composite": "Composite Lb-DNN", "tracking": "Tracking-error-based Lb-DNN"}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.3), sharey=True)
    for ax, name in zip(axes, ("paper", "published")):
        for m in ("tracking", "composite"):
            rows = [r["e_rms_deg_window"] for r in runs if r["preset"] == name and r["method"] == m]
            x = [0.5 * (a + b) for a, b in runs[0]["windows_s"]]
            _band(ax, x, rows, colors[m], labels[m])
        ax.axvline(100, color="0.4", ls=":", lw=1)
        ax.text(102, 0.95, "end of the paper's run", transform=ax.get_xaxis_transform(), fontsize=8, color="0.3",
                va="top")
        ax.set_yscale("log")
        ax.set_xlabel("t (s), centre of the window")
        ax.set_title(f"preset {name}", fontsize=10)
        ax.grid(alpha=0.3, which="both", lw=0.4)
    axes[0].set_ylabel("‖e‖ RMS per window (deg)")
    axes[0].legend(fontsize=8, loc="lower left")
    fig.suptitle(f"Two-link, 1000 s runs: ‖e‖ RMS over [50, 100] s, then over each 100 s window; median (dots), "
                 f"range (band) and each seed (thin) over seeds {seeds[0]}–{seeds[-1]}", fontsize=10)
    fig.tight_layout()
    paths = save_figure(fig, out, "claims_over_time")
    plt.close(fig)
    return paths


def figure_sweep(runs, out: Path, alpha3s, kfs) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("e_rms_deg_50_100", "‖e‖ RMS over [50, 100] s (deg)", "early tracking"),
              (lambda r: r["e_rms_deg_window"][-1], "‖e‖ RMS over [900, 1000] s (deg)", "late tracking"),
              ("f_err_test_end", "test-set f error at 1000 s (rad/s²)", "test-set error"))
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    colors = dict(zip(kfs, ("tab:green", "tab:blue", "tab:purple")))
    for ax, (key, ylabel, ttl) in zip(axes, panels):
        get = key if callable(key) else (lambda r, k=key: r[k])
        for j, kf in enumerate(kfs):
            xs = np.arange(len(alpha3s)) + (j - 1) * 0.18
            for x, a3 in zip(xs, alpha3s):
                vals = [get(r) for r in runs if r["alpha3"] == a3 and r["k_f"] == kf]
                ax.scatter([x] * len(vals), vals, s=14, color=colors[kf], alpha=0.7)
                ax.plot([x - 0.07, x + 0.07], [np.median(vals)] * 2, color=colors[kf], lw=2)
            ax.plot([], [], "o", color=colors[kf], label=f"k_f = {kf:g}")
        ax.set_xticks(np.arange(len(alpha3s)))
        ax.set_xticklabels(["α3 ≈ 0" if a == ALPHA3_ZERO else f"α3 = {a:g}" for a in alpha3s])
        ax.set_yscale("log")
        ax.set_ylabel(ylabel)
        ax.set_title(ttl, fontsize=10)
        ax.grid(alpha=0.3, which="both", lw=0.4)
    axes[0].legend(fontsize=8)
    fig.suptitle("Composite law, two-link, paper preset, 1000 s: dots = seeds, bars = medians", fontsize=10)
    fig.tight_layout()
    paths = save_figure(fig, out, "alpha3_kf")
    plt.close(fig)
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/claims_over_time")
    p.add_argument("--duration", type=float, default=1000.0)
    p.add_argument("--seeds", type=int, default=5, help="seeds of part 1 (0..N-1)")
    p.add_argument("--sweep-seeds", type=int, default=3, help="seeds of part 2 (0..N-1)")
    p.add_argument("--redraw", action="store_true", help="only redraw the figures from OUT/claims_over_time.json")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.redraw:
        data = json.loads((out / "claims_over_time.json").read_text())
        figure_long(data["long"], out, sorted({r["seed"] for r in data["long"]}))
        figure_sweep(data["sweep"], out, (ALPHA3_ZERO, 5.0, 20.0), (10.0, 20.0, 50.0))
        return 0
    seeds = list(range(args.seeds))
    long_runs = []
    for name in ("paper", "published"):
        for s in seeds:
            for m in ("composite", "tracking"):
                long_runs.append(one_run(configure(name, s, args.duration, m)))
                r = long_runs[-1]
                print(f"{name} seed {s} {m}: " + " ".join(f"{v:.3f}" for v in r["e_rms_deg_window"])
                      + f" | test {r['f_err_test_100']:.3f} → {r['f_err_test_end']:.3f} ({r['wall_s']} s)",
                      file=sys.stderr)
    alpha3s, kfs = (ALPHA3_ZERO, 5.0, 20.0), (10.0, 20.0, 50.0)
    sweep_runs = []
    for a3 in alpha3s:
        for kf in kfs:
            for s in range(args.sweep_seeds):
                sweep_runs.append(one_run(configure("paper", s, args.duration, "composite", alpha3=a3, k_f=kf)))
                r = sweep_runs[-1]
                print(f"α3={a3:g} k_f={kf:g} seed {s}: early {r['e_rms_deg_50_100']:.3f} late "
                      f"{r['e_rms_deg_window'][-1]:.3f} test {r['f_err_test_end']:.3f}", file=sys.stderr)
    from lbdnn import __version__

    atomic_write_json(out / "claims_over_time.json",
                      {"lbdnn_version": __version__, "duration_s": args.duration, "window_s": WINDOW,
                       "command": "python scripts/claims_over_time.py " + " ".join(argv or sys.argv[1:]),
                       "alpha3_zero_stands_for": ALPHA3_ZERO, "long": long_runs, "sweep": sweep_runs})
    figure_long(long_runs, out, seeds)
    figure_sweep(sweep_runs, out, alpha3s, kfs)
    print(json.dumps({"written": str(out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
