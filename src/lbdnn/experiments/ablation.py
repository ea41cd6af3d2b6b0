"""The paper's Table II ablation as a sweep: ``lbdnn run ablation`` or ``lbdnn sweep --ablation [--seeds N] [--duration S] --out DIR``.

Two-link, paper preset gains for every run; architectures (3,3), (4,3), (4,4), (5,5), (5,10), (10,10)
as (hidden layers, neurons) × {tracking, composite} × N seeds.  Writes ``table.md`` in Table II's layout
(mean ± std [95 % bootstrap interval of the mean] per metric, the "% decrease" row, a paired Wilcoxon signed-rank test of
composite vs tracking across seeds, the paper's numbers beside ours), ``metrics.json`` with the same
numbers and ``ablation.png`` (per-architecture box plots with every seed).
"""
from __future__ import annotations

import math
from pathlib import Path

from .._version import __version__
from ..errors import SettingsError
from ..figure_options import plain_log_labels
from ..io import atomic_write_json, atomic_write_text, save_figure
from ..methods import color as method_color
from ..metrics import steady_start
from ..seed_table import INTERVAL_NOTE, fmt, fmt_stat, stats
from .sweeps import aggregate, expand, run_sweep

ARCHITECTURES = ((3, 3), (4, 3), (4, 4), (5, 5), (5, 10), (10, 10))
METHODS = ("tracking", "composite")
METRICS = ("e_rms_deg", "u_rms", "f_err_traj", "f_err_test")
METRIC_TITLES = {"e_rms_deg": "‖e‖ RMS (deg)", "u_rms": "‖u‖ RMS (N·m)", "f_err_traj": "f err on-traj. (rad/s²)",
                 "f_err_test": "final test f err (rad/s²)"}

#: Table II as published (single runs, MATLAB): (e_rms_deg, u_rms, f_err_traj, f_err_test).
PAPER_TABLE_II = {
    (3, 3): {"tracking": (0.731, 7.484, 0.430, 0.954), "composite": (0.315, 7.944, 0.138, 0.140),
             "decrease": (56.97, -6.14, 67.77, 85.29)},
    (4, 3): {"tracking": (3.338, 7.021, 1.636, 0.725), "composite": (0.338, 7.957, 0.154, 0.325),
             "decrease": (89.87, -13.33, 90.58, 55.024)},
    (4, 4): {"tracking": (0.685, 7.731, 0.426, 0.759), "composite": (0.309, 7.957, 0.132, 0.154),
             "decrease": (54.85, -2.87, 68.93, 79.64)},
    (5, 5): {"tracking": (0.664, 7.800, 0.395, 1.22), "composite": (0.307, 7.955, 0.131, 0.342),
             "decrease": (53.69, -1.99, 66.87, 72.04)},
    (5, 10): {"tracking": (0.351, 7.940, 0.192, 1.010), "composite": (0.308, 7.959, 0.130, 0.110),
              "decrease": (12.41, -0.235, 32.13, 89.07)},
    (10, 10): {"tracking": (0.584, 8.826, 1.330, 2.624), "composite": (0.307, 7.965, 0.130, 0.206),
               "decrease": (47.34, 9.75, 90.22, 92.15)},
}


def ablation_spec(seeds: int = 5, duration: float | None = None, architectures=ARCHITECTURES) -> dict:
    """The sweep mapping of the ablation (``base``, ``runs`` = architectures, ``grid`` = methods × seeds)."""
    if seeds < 2:       # (`lbdnn run ablation` and `lbdnn sweep --ablation` alike)
        raise SettingsError("--seeds", f"the ablation's paired test needs at least 2 seeds, got {seeds}")
    from ..limits import check_count

    check_count("--seeds", seeds, "seeds")
    base = {"experiment": "two-link", "preset": "paper"}
    if duration is not None:
        if not (duration > 0 and math.isfinite(duration)):
            raise SettingsError("--duration", f"must be > 0 and finite, got {duration}")
        base["sim"] = {"duration": float(duration)}
        base["metrics"] = {"steady_start": 50.0 if duration > 100.0 else 0.5 * float(duration)}
    return {"base": base,
            "runs": [{"network": {"hidden_layers": k, "neurons": L}} for k, L in architectures],
            "grid": {"methods": [[m] for m in METHODS], "seed": list(range(seeds))}}


def _arch(rec) -> tuple[int, int]:
    n = rec["settings"]["network"]
    return n["hidden_layers"], n["neurons"]


def _wilcoxon(comp, track) -> dict:
    """Paired signed-rank test of composite vs tracking (pairs with both values)."""
    from scipy.stats import wilcoxon

    pairs = [(c, t) for c, t in zip(comp, track) if c is not None and t is not None]
    out = {"n_pairs": len(pairs), "statistic": None, "p_two_sided": None, "p_composite_lower": None,
           "composite_lower_in": sum(1 for c, t in pairs if c < t)}
    if len(pairs) < 2 or all(c == t for c, t in pairs):
        return out
    c = [p[0] for p in pairs]
    t = [p[1] for p in pairs]
    two = wilcoxon(c, t, alternative="two-sided")
    one = wilcoxon(c, t, alternative="less")
    out.update(statistic=float(two.statistic), p_two_sided=float(two.pvalue), p_composite_lower=float(one.pvalue))
    return out


def ablation_numbers(records) -> dict:
    """Per architecture: per-method statistics, % decrease of the means, Wilcoxon tests; keyed "k×L"."""
    by = {}
    for rec in records:
        by.setdefault(_arch(rec), {}).setdefault(rec["method"], {})[rec["settings"]["seed"]] = rec
    out = {}
    for arch in ARCHITECTURES:
        if arch not in by:
            continue
        d = by[arch]
        seeds = sorted(set().union(*(set(v) for v in d.values())))
        entry = {"layers": arch[0], "neurons": arch[1], "seeds": seeds, "methods": {}, "pct_decrease": {},
                 "wilcoxon": {}, "paper": {m: dict(zip(METRICS, PAPER_TABLE_II[arch][m])) for m in
                                           ("tracking", "composite", "decrease")}}
        vals = {}
        for m in METHODS:
            recs = d.get(m, {})
            vals[m] = {k: [(recs[s]["metrics"].get(k) if s in recs and not recs[s]["metrics"].get("diverged")
                            else None) for s in seeds] for k in METRICS}
            entry["methods"][m] = {k: stats(vals[m][k]) for k in METRICS}
            entry["methods"][m]["n_diverged"] = sum(1 for s in seeds if s in recs and recs[s]["metrics"].get("diverged"))
        for k in METRICS:
            mt, mc = entry["methods"]["tracking"][k]["mean"], entry["methods"]["composite"][k]["mean"]
            entry["pct_decrease"][k] = None if (mt is None or mc is None or mt == 0) else 100.0 * (mt - mc) / mt
            entry["wilcoxon"][k] = _wilcoxon(vals["composite"][k], vals["tracking"][k])
        out[f"{arch[0]}x{arch[1]}"] = entry
    return out


def _p(v) -> str:
    return "N/A" if v is None else f"{v:.3g}"


def ablation_table(numbers: dict, settings: dict) -> str:
    head = ["Layers", "Neurons", "Adaptation law"]
    for k in METRICS:
        head += [METRIC_TITLES[k], "paper"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    labels = {"tracking": "Tracking error-based", "composite": "Composite"}
    for name, e in numbers.items():
        k_, L = str(e["layers"]), str(e["neurons"])
        for m in METHODS:
            st = e["methods"][m]
            cells = [k_, L, labels[m] + (f" ({st['n_diverged']} diverged)" if st["n_diverged"] else "")]
            for k in METRICS:
                cells += [fmt_stat(st[k]), fmt(e["paper"][m][k])]
            lines.append("| " + " | ".join(cells) + " |")
        cells = [k_, L, "% decrease"]
        for k in METRICS:
            v = e["pct_decrease"][k]
            cells += ["N/A" if v is None else f"{v:.2f}", f"{e['paper']['decrease'][k]:g}"]
        lines.append("| " + " | ".join(cells) + " |")
        cells = [k_, L, "Wilcoxon p (two-sided / composite lower); composite lower in"]
        for k in METRICS:
            w = e["wilcoxon"][k]
            cells += [f"{_p(w['p_two_sided'])} / {_p(w['p_composite_lower'])}; {w['composite_lower_in']}/{w['n_pairs']}",
                      ""]
        lines.append("| " + " | ".join(cells) + " |")
    n = settings["seeds"]
    note = (f"\nTwo-link, preset `paper` gains for every run, {n} seeds (0..{n - 1}; a seed fixes θ̂(0) and the "
            f"noise, the same for both laws), {settings['duration']:g} s runs, ‖e‖ and the on-trajectory function "
            f"error over [{settings['steady_start']:g}, {settings['duration']:g}] s, ‖u‖ over the whole run, test-set "
            "error over the 100 fixed test points at the end. Cells: " + INTERVAL_NOTE
            + "; \"paper\": Table II of the paper (single runs, MATLAB, Euler at 0.01 s). "
            "% decrease = 100 (tracking − composite) / tracking of the means (negative: composite higher). "
            "Wilcoxon: paired signed-rank test (scipy.stats.wilcoxon, exact) of composite vs tracking across "
            f"seeds; with {n} pairs the smallest possible p is {2 / 2 ** n:.3g} two-sided, {1 / 2 ** n:.3g} "
            "one-sided (composite lower).\n")
    return "\n".join(lines) + "\n" + note


def ablation_figure(numbers: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 4, figsize=(18, 4.4))
    names = list(numbers)
    rng = np.random.default_rng(0)
    for ax, k in zip(axes, METRICS):
        for j, m in enumerate(METHODS):
            pos = np.arange(len(names)) + (j - 0.5) * 0.36
            data = [numbers[a]["methods"][m][k]["values"] for a in names]
            bp = ax.boxplot([d if d else [np.nan] for d in data], positions=pos, widths=0.3, patch_artist=True,
                            showfliers=False, medianprops={"color": "k"})
            for b in bp["boxes"]:
                b.set_facecolor(method_color(m))
                b.set_alpha(0.35)
            for p, d in zip(pos, data):
                ax.scatter(p + rng.uniform(-0.06, 0.06, len(d)), d, s=12, color=method_color(m), zorder=3)
            ax.scatter(pos, [numbers[a]["paper"][m][k] for a in names], marker="x", s=40, color=method_color(m),
                       edgecolor=None, linewidths=1.5, zorder=4, label=f"{m} (paper)")
            ax.plot([], [], "o", color=method_color(m), label=f"{m} (ours, seeds)")
        ax.set_xticks(np.arange(len(names)))
        ax.set_xticklabels([n.replace("x", "×") for n in names])
        ax.set_xlabel("architecture (layers × neurons)")
        ax.set_title(METRIC_TITLES[k])
        if k != "u_rms":
            ax.set_yscale("log")
            plain_log_labels(ax)
        ax.grid(alpha=0.3, which="both")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle("Table II ablation, two-link: boxes and dots = our seeds, × = the paper's single run", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    (p,) = save_figure(fig, out, "ablation", formats=("png",), dpi=130)
    plt.close(fig)
    return p


def run_ablation(out, seeds: int = 5, duration: float | None = None, workers: int | None = None,
                 dask: str | None = None, progress: bool = True, echo=print, architectures=ARCHITECTURES) -> dict:
    """Run (or resume) the ablation sweep into ``out`` and write its table, numbers and figure."""
    spec = ablation_spec(seeds, duration, architectures)
    runs = expand(spec)
    dur = runs[0].settings["sim"]["duration"]
    settings = {"seeds": seeds, "duration": dur,
                "steady_start": steady_start(dur, runs[0].settings["metrics"]["steady_start"]),
                "architectures": [list(a) for a in architectures]}

    def report(records, out_dir):
        nums = ablation_numbers(records)
        text = ablation_table(nums, settings)
        if len(records) < len(runs):
            text += f"\n**Incomplete:** {len(records)} of {len(runs)} runs done; rerun to finish.\n"
        agg = aggregate(records) if records else {}
        result = {"lbdnn_version": __version__, "runs_done": len(records), "runs_expected": len(runs),
                  "settings": settings, "ablation": nums, "groups": agg.get("groups", [])}
        atomic_write_text(Path(out_dir) / "table.md", text)
        if nums:
            ablation_figure(nums, Path(out_dir))
        atomic_write_json(Path(out_dir) / "metrics.json", result)
        return result

    return run_sweep(runs, out, workers=workers, dask=dask, progress=progress, echo=echo, report=report)
