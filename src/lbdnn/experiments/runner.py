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
from ..errors import DivergenceError, SettingsError
from ..folder_lock import locked_folder
from ..io import atomic_write_json, atomic_write_text
from ..limits import check_run_resources
from ..simulator import simulate
from . import common

#: experiment name → module with METRIC_KEYS, metrics(res, cfg, ctrl), table(cfg, metrics), figures(cfg, results, out)
EXPERIMENT_MODULES = {"two-link": "lbdnn.experiments.two_link", "uuv": "lbdnn.experiments.uuv",
                      "panda": "lbdnn.experiments.panda", "custom": "lbdnn.experiments.custom"}


def experiment_module(name: str):
    return importlib.import_module(EXPERIMENT_MODULES[name])


def run_method(cfg: ExperimentConfig, method: str, progress=None, context=None):
    """Simulate one method; returns ``(result or None, metrics dict)``.

    A diverged run, or a method that fails on this plant (e.g. the MPC on a plant whose dynamics
    CasADi cannot trace), gives ``None`` and metrics of ``None`` with ``diverged``/``failed`` and the
    error; bad settings (:class:`SettingsError`) and Ctrl-C still stop the whole run.
    """
    mod = experiment_module(cfg.experiment)
    ctx = context or prepare(cfg)
    plant, reference = ctx["plant"], ctx["reference"]
    t0 = time.perf_counter()

    def failure(kind: str, error: str):
        out = {k: None for k in mod.METRIC_KEYS}
        out.update({"diverged": kind == "diverged", "error": error, "wall_s": round(time.perf_counter() - t0, 3)})
        if kind == "failed":
            out["failed"] = True
        return None, out

    try:
        ctrl = common.build_controller(cfg, method, plant, reference, theta0=ctx["theta0"], network=ctx["network"])
        res = simulate(plant, ctrl, reference, cfg.x0, cfg.xd0, common.sim_options(cfg), noise=ctx["noise"],
                       test_points=ctx["test_points"], progress=progress)
    except DivergenceError as exc:
        return failure("diverged", str(exc))
    except (SettingsError, KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - one method's failure must not lose the others' results
        return failure("failed", f"{method} failed: {type(exc).__name__}: {exc}")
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
                   echo=print, wait: bool = False) -> dict:
    """Run all of ``cfg.methods``; write results under ``out`` (if given); return the metrics dict.

    ``out`` is checked and locked before any work (one writer per folder, :mod:`lbdnn.folder_lock`;
    ``wait=True`` waits for another writer instead of refusing).  A method that fails (diverges, or
    its controller cannot be built for this plant) is marked in ``metrics.json`` with its error; the
    other methods' results are written all the same.
    """
    check_run_resources(cfg)
    if out is None:
        return _run_all(cfg, None, progress, echo)
    with locked_folder(out, wait=wait) as folder:
        for stale in ("metrics.json", "table.md"):   # a stale metrics.json beside new logs would pass for a complete run
            (folder / stale).unlink(missing_ok=True)
        return _run_all(cfg, folder, progress, echo)


def _run_all(cfg: ExperimentConfig, out: Path | None, progress: bool, echo) -> dict:
    mod = experiment_module(cfg.experiment)
    ctx = prepare(cfg)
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
        for method, res in results.items():
            if res is not None:
                res.to_npz(out / f"{method}.npz")
        atomic_write_text(out / "table.md", mod.table(cfg, methods))
        mod.figures(cfg, results, out)
        atomic_write_json(out / "metrics.json", summary)   # last: its presence means the run is complete
    return summary
