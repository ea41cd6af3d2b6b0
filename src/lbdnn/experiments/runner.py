"""Run an experiment: every method on the same plant, seed, noise and initial weights.

``run_experiment(cfg, out)`` writes ``metrics.json`` (with the settings), ``table.md``,
the figures and one ``<method>.npz`` log per method, each atomically.
"""
from __future__ import annotations

import importlib
import time
from pathlib import Path

from tqdm.auto import tqdm

from .. import __version__
from ..config import ExperimentConfig
from ..errors import DivergenceError
from ..io import atomic_write_json, atomic_write_text
from ..simulator import simulate
from . import common

#: experiment name → module with METRIC_KEYS, metrics(res, cfg, ctrl), table(cfg, metrics), figures(cfg, results, out)
EXPERIMENT_MODULES = {"two-link": "lbdnn.experiments.two_link", "uuv": "lbdnn.experiments.uuv",
                      "custom": "lbdnn.experiments.custom"}


def experiment_module(name: str):
    return importlib.import_module(EXPERIMENT_MODULES[name])


def run_method(cfg: ExperimentConfig, method: str, progress=None, context=None):
    """Simulate one method; returns ``(result or None, metrics dict)``."""
    mod = experiment_module(cfg.experiment)
    ctx = context or prepare(cfg)
    plant, reference = ctx["plant"], ctx["reference"]
    ctrl = common.build_controller(cfg, method, plant, reference, theta0=ctx["theta0"], network=ctx["network"])
    t0 = time.perf_counter()
    try:
        res = simulate(plant, ctrl, reference, cfg.x0, cfg.xd0, common.sim_options(cfg), noise=ctx["noise"],
                       test_points=ctx["test_points"], progress=progress)
    except DivergenceError as exc:
        out = {k: None for k in mod.METRIC_KEYS}
        out.update({"diverged": True, "error": str(exc), "wall_s": time.perf_counter() - t0})
        return None, out
    out = mod.metrics(res, cfg, ctrl)
    out["diverged"] = False
    out["wall_s"] = round(time.perf_counter() - t0, 3)
    if hasattr(ctrl, "solve_stats"):
        out.update(ctrl.solve_stats())
    return res, out


def prepare(cfg: ExperimentConfig) -> dict:
    """What every method of one run shares: plant, reference, θ̂(0), test points, noise."""
    plant = common.build_plant(cfg)
    reference = common.build_reference(cfg)
    network = common.build_network(cfg)
    return {"plant": plant, "reference": reference, "network": network,
            "theta0": common.initial_weights(cfg, network), "test_points": common.test_set(cfg),
            "noise": common.noise_for(cfg, reference)}


def run_experiment(cfg: ExperimentConfig, out: str | Path | None = None, progress: bool = True,
                   echo=print) -> dict:
    """Run all of ``cfg.methods``; write results under ``out`` (if given); return the metrics dict."""
    mod = experiment_module(cfg.experiment)
    ctx = prepare(cfg)
    if out is not None:   # a stale metrics.json beside new logs would pass for a complete run
        Path(out, "metrics.json").unlink(missing_ok=True)
    steps = int(round(cfg.sim.duration / cfg.sim.dt))
    results, methods = {}, {}
    bar = tqdm(total=steps * len(cfg.methods), disable=not progress, unit="step", desc=cfg.experiment,
               mininterval=0.5, dynamic_ncols=True)
    try:
        for method in cfg.methods:
            bar.set_postfix_str(method)
            res, met = run_method(cfg, method, progress=bar.update, context=ctx)
            results[method] = res
            methods[method] = met
            if res is None:
                echo(f"{method}: {met['error']}")
    finally:
        bar.close()
    summary = {"experiment": cfg.experiment, "seed": cfg.seed, "preset": cfg.preset, "lbdnn_version": __version__,
               "config": cfg.to_dict(), "methods": methods}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        for method, res in results.items():
            if res is not None:
                res.to_npz(out / f"{method}.npz")
        atomic_write_text(out / "table.md", mod.table(cfg, methods))
        mod.figures(cfg, results, out)
        atomic_write_json(out / "metrics.json", summary)   # last: its presence means the run is complete
    return summary
