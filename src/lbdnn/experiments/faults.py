"""``lbdnn run faults``: how each method degrades under each fault (two-link, docs/faults.md).

Every method (default composite, tracking, observer, PD) runs on the two-link under each fault of
:func:`fault_cases` — one moderate setting each, timed relative to the run's duration ``T`` so a shorter
run keeps the faults inside its metric window ``[T/2, T]`` — with the same seed, θ̂(0), noise and fault
realization.  Written to ``--out DIR``, each file atomically:

- ``DIR/<fault>/<method>.npz`` — the log (with the settings and the lbdnn version),
- ``DIR/table.md`` — ‖e‖ RMS (deg) and ‖u‖ RMS per method per fault, with the ratio to the no-fault run,
- ``DIR/metrics.json`` — everything, **written last**: its presence means the run is complete (a stale
  one is removed before the first simulation, so an interrupted run leaves none).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from .._version import __version__
from .. import methods as method_registry
from ..config import ExperimentConfig, json_safe
from ..errors import SettingsError
from ..faults import Actuator, Drift, Dropout, FaultConfig, Spikes, StuckSensor
from ..io import atomic_write_json, atomic_write_text

DEFAULT_METHODS = ("composite", "tracking", "observer", "pd")
KEYS = ("e_rms_deg", "u_rms")


def fault_cases(duration: float) -> dict[str, FaultConfig]:
    """The documented fault settings for a run of ``duration`` T seconds (one moderate setting each)."""
    T = float(duration)
    return {
        "none": FaultConfig(),
        # 10 % of the samples lost at random (the controller sees lost feedback: the open-loop law)
        "dropout": FaultConfig(dropout=Dropout(probability=0.1)),
        # each entry of [x, ẋ] carries a ±100 σ outlier with probability 1 % per sample (≈ 4 % of samples)
        "spikes": FaultConfig(spikes=Spikes(probability=0.01, magnitude=100.0, units="std")),
        # joint 2's position encoder (x2) stuck at its value from 0.6 T for 0.02 T (2 s of a 100 s run)
        "stuck": FaultConfig(stuck=StuckSensor(start=0.6 * T, duration=0.02 * T, entries=(1,))),
        # |u_i| ≤ 5 N·m (steady-state peaks ≈ 6.1 and 1.5 N·m; the initial transient needs ≈ 77)
        "saturation": FaultConfig(actuator=Actuator(limit=5.0)),
        # the same saturation, the controller told the applied u after each step (anti-windup)
        "saturation_aw": FaultConfig(actuator=Actuator(limit=5.0, report_applied=True)),
        # |du_i/dt| ≤ 50 N·m/s (above the steady-state peaks ≈ 44 N·m/s; the start needs ≈ 680), from u = 0
        "rate_limit": FaultConfig(actuator=Actuator(rate=50.0)),
        # the same rate limit with the applied u reported (anti-windup)
        "rate_limit_aw": FaultConfig(actuator=Actuator(rate=50.0, report_applied=True)),
        # both joints' viscous friction doubles, ramped over [0.3 T, 0.6 T]
        "drift": FaultConfig(drift=Drift(parameters=("f1", "f2"), factor=2.0, t_start=0.3 * T, t_end=0.6 * T)),
    }


def run_faults(cfg: ExperimentConfig, out: str | Path | None = None, progress: bool = True, echo=print,
               cases: dict[str, FaultConfig] | None = None) -> dict:
    """Run ``cfg.methods`` under every fault case; write ``out`` (if given, held with the folder's write
    lock, :mod:`lbdnn.folder_lock`); return the summary."""
    if out is None:
        return _run_faults(cfg, None, progress, echo, cases)
    from ..folder_lock import locked_folder

    with locked_folder(out) as folder:
        return _run_faults(cfg, folder, progress, echo, cases)


def _run_faults(cfg, out, progress, echo, cases) -> dict:
    from tqdm.auto import tqdm

    from .runner import prepare, run_method

    cases = fault_cases(cfg.sim.duration) if cases is None else cases
    if "none" not in cases:
        raise SettingsError("faults", "the cases must include the no-fault run \"none\" (the ratios' baseline)")
    if out is not None:
        (out / "metrics.json").unlink(missing_ok=True)   # never leave a stale "complete" marker beside new logs
    steps = int(round(cfg.sim.duration / cfg.sim.dt))
    bar = tqdm(total=steps * len(cfg.methods) * len(cases), disable=not progress, unit="step", desc="faults",
               mininterval=0.5, dynamic_ncols=True)
    results: dict = {}
    t0 = time.perf_counter()
    try:
        for name, fc in cases.items():
            fcfg = dataclasses.replace(cfg, faults=fc)
            ctx = prepare(fcfg)
            results[name] = {}
            for method in cfg.methods:
                bar.set_postfix_str(f"{name}/{method}")
                res, met = run_method(fcfg, method, progress=bar.update, context=ctx)
                if res is not None:
                    if out is not None:
                        res.to_npz(out / name / f"{method}.npz", metadata={"fault_case": name})
                    met.update({k: int(v.sum()) for k, v in res.faults.items() if v.dtype == bool})
                else:
                    echo(f"{name}/{method}: {met['error']}")
                results[name][method] = met
    finally:
        bar.close()
    base = results["none"]
    for name, per in results.items():
        for method, met in per.items():
            b = base.get(method, {})
            for k in KEYS:
                v, v0 = met.get(k), b.get(k)
                met[f"{k}_ratio"] = (v / v0) if (v is not None and v0) else None
    summary = {"experiment": "faults", "system": "two-link", "seed": cfg.seed, "preset": cfg.preset,
               "lbdnn_version": __version__, "duration": cfg.sim.duration, "wall_s": round(time.perf_counter() - t0, 1),
               "faults": {name: {"description": fc.describe(), "settings": _settings(fc)} for name, fc in cases.items()},
               "config": cfg.to_dict(), "methods": results}
    if out is not None:
        atomic_write_text(out / "table.md", table(cfg, summary))
        atomic_write_json(out / "metrics.json", summary)   # last: its presence means the run is complete
    return summary


def _settings(fc: FaultConfig) -> dict:
    return json_safe(dataclasses.asdict(fc))


def _cell(met: dict, key: str) -> str:
    if met.get("diverged"):
        return "diverged"
    v, r = met.get(key), met.get(f"{key}_ratio")
    if v is None:
        return "N/A"
    return f"{v:.3f} (×{r:.2f})" if r is not None else f"{v:.3f}"


def table(cfg: ExperimentConfig, summary: dict) -> str:
    """Two tables (‖e‖ RMS and ‖u‖ RMS): rows faults, columns methods, the ratio to the no-fault run in parentheses."""
    methods = method_registry.ordered(cfg.methods)
    parts = []
    for key, title in (("e_rms_deg", "‖e‖ RMS (deg)"), ("u_rms", "‖u‖ RMS (N·m)")):
        head = f"**{title}** (× ratio to the no-fault run)\n\n| Fault | " + " | ".join(method_registry.label(m) for m in methods) \
            + " |\n|---|" + "---|" * len(methods) + "\n"
        rows = [f"| {name} | " + " | ".join(_cell(per.get(m, {}), key) for m in methods) + " |"
                for name, per in summary["methods"].items()]
        parts.append(head + "\n".join(rows) + "\n")
    faults = "\n".join(f"- `{name}`: {v['description']}" for name, v in summary["faults"].items())
    from ..metrics import steady_start

    T = cfg.sim.duration
    ss = steady_start(T, cfg.metrics.steady_start)
    note = (f"\nTwo-link, preset `{cfg.preset}`, seed {cfg.seed}, {T:g} s, SNR {cfg.sim.effective_snr:g} dB; "
            f"‖e‖ over [{ss:g}, {T:g}] s, ‖u‖ (applied) over the whole run.\nFaults:\n{faults}\n")
    return "\n".join(parts) + note
