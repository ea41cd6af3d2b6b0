"""``lbdnn plot DIR``: redraw every figure of a saved run without rerunning it.

A run folder (written by ``lbdnn run``) holds ``metrics.json`` with the full settings and one
``<method>.npz`` log per method.  This rebuilds the settings from ``metrics.json``
(:func:`lbdnn.config.from_saved_dict`), loads the logs
(:meth:`lbdnn.results.SimulationResult.from_npz`) and calls the experiment's own
``figures(cfg, results, out)``, so the figures are the ones the run drew (after a change to the
plotting code, the new ones).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from .errors import SettingsError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="DIR", help="folder of a saved run (with metrics.json and <method>.npz)")
    parser.add_argument("--out", default=None, help="write the figures here instead of DIR")


def load_run(run_dir):
    """``(cfg, results)`` of a saved run: settings from ``metrics.json``, logs from ``<method>.npz``.

    A method without a log (it diverged) maps to ``None``, as in :func:`lbdnn.experiments.runner.run_experiment`.
    """
    from .config import from_saved_dict
    from .results import SimulationResult

    run_dir = Path(run_dir)
    meta = run_dir / "metrics.json"
    if not run_dir.is_dir():
        raise SettingsError("DIR", f"no such folder: {run_dir}")
    if not meta.is_file():
        raise SettingsError("DIR", f"{run_dir} holds no metrics.json (not a finished run of `lbdnn run`)")
    try:
        summary = json.loads(meta.read_text())
    except (OSError, ValueError) as exc:
        raise SettingsError(str(meta), f"cannot read: {exc}") from None
    cfg = from_saved_dict(summary)
    results = {}
    for method in cfg.methods:
        log = run_dir / f"{method}.npz"
        try:
            results[method] = SimulationResult.from_npz(log) if log.is_file() else None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SettingsError(str(log), f"cannot read the log: {exc}") from None
    return cfg, results


def redraw(run_dir, out=None) -> list[Path]:
    """Redraw the figures of the run in ``run_dir`` into ``out`` (default ``run_dir``); returns their paths."""
    from .experiments.runner import experiment_module

    cfg, results = load_run(run_dir)
    out = Path(out or run_dir)
    out.mkdir(parents=True, exist_ok=True)
    return list(experiment_module(cfg.experiment).figures(cfg, results, out) or [])


def run(args) -> int:
    paths = redraw(args.run_dir, args.out)
    for p in paths:
        print(p)
    return 0
