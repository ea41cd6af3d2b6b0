"""Run an experiment: every method on the same plant, seed, noise and initial weights.

``run_experiment(cfg, out)`` writes ``metrics.json`` (with the settings), ``table.md``,
the figures and one ``<method>.npz`` log per method, each atomically.
"""
from __future__ import annotations

import time
from pathlib import Path

from tqdm.auto import tqdm

from .._version import __version__
from ..config import ExperimentConfig
from ..errors import DivergenceError, SettingsError
from ..folder_lock import locked_folder
from ..io import atomic_write_json, atomic_write_text
from ..limits import check_run_resources
from ..simulator import simulate
from . import common
from .registry import check, get_experiment


def run_method(cfg: ExperimentConfig, method: str, progress=None, context=None):
    """Simulate one ``method`` of ``cfg``; returns ``(result or None, metrics dict)``.

    ``progress`` is called with the number of steps done; ``context`` is what :func:`prepare` returns
    (shared by the methods of one run; built from ``cfg`` when not given).  A diverged run, or a method
    that fails on this plant (e.g. the MPC on a plant whose dynamics CasADi cannot trace), gives ``None``
    and metrics of ``None`` with ``diverged``/``failed`` and the error; bad settings
    (:class:`SettingsError`) and Ctrl-C still stop the whole run.
    """
    exp = get_experiment(cfg.experiment)
    ctx = context or prepare(cfg)
    plant, reference = ctx["plant"], ctx["reference"]
    t0 = time.perf_counter()

    def failure(kind: str, error: str):
        out = {k: None for k in exp.metric_keys}
        out.update({"diverged": kind == "diverged", "error": error, "wall_s": round(time.perf_counter() - t0, 3)})
        if kind == "failed":
            out["failed"] = True
        return None, out

    try:
        ctrl = common.build_controller(cfg, method, plant, reference, theta0=ctx["theta0"], network=ctx["network"])
        res = simulate(plant, ctrl, reference, cfg.x0, cfg.xd0, sim_options(cfg, plant, reference),
                       noise=ctx["noise"], test_points=ctx["test_points"], progress=progress)
    except DivergenceError as exc:
        return failure("diverged", str(exc))
    except (SettingsError, KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - one method's failure must not lose the others' results
        return failure("failed", f"{method} failed: {type(exc).__name__}: {exc}")
    out = exp.metrics(res, cfg, ctrl)
    out["diverged"] = False
    out["wall_s"] = round(time.perf_counter() - t0, 3)
    if hasattr(ctrl, "solve_stats"):
        out.update(ctrl.solve_stats())
    return res, out


def sim_options(cfg: ExperimentConfig, plant, reference):
    """The simulator's options of one method's run (:func:`lbdnn.experiments.common.sim_options`), with the
    experiment's own integrator where it has one (MuJoCo for a URDF arm with ``robot.truth = "mujoco"``);
    built afresh for every method, as an engine keeps state."""
    exp = get_experiment(cfg.experiment)
    engine = exp.integrator(cfg, plant) if exp.integrator is not None else None
    return common.sim_options(cfg, reference, integrator=engine)


def prepare(cfg: ExperimentConfig) -> dict:
    """What every method of one run shares: plant, reference, θ̂(0), test points, noise (``cfg`` checked first)."""
    exp = get_experiment(check(cfg).experiment)
    plant = exp.plant(cfg)
    reference = exp.reference(cfg)
    network = common.build_network(cfg)
    return {"plant": plant, "reference": reference, "network": network,
            "theta0": common.initial_weights(cfg, network), "test_points": common.test_set(cfg, reference),
            "noise": common.noise_for(cfg, reference)}


def run_experiment(cfg: ExperimentConfig, out: str | Path | None = None, progress: bool = True,
                   echo=print, wait: bool = False) -> dict:
    """Run all of ``cfg.methods``; write results under ``out`` (if given); return the metrics dict.

    ``progress``: show a progress bar; ``echo``: where a failed method's message goes (default ``print``).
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
    exp = get_experiment(cfg.experiment)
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
        atomic_write_text(out / "table.md", exp.table(cfg, methods))
        exp.figures(cfg, results, out)
        atomic_write_json(out / "metrics.json", summary)   # last: its presence means the run is complete
    return summary
