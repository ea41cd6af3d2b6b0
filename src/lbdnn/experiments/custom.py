"""Your own system: any plant and reference given in the settings (``experiment = "custom"``).

The plant (a :class:`lbdnn.plants.Plant` subclass) and the reference (a
:class:`lbdnn.references.Reference` subclass) are named by ``plant`` and ``reference`` as
``"module:Class"`` or ``"path/to/file.py:Class"``; every method runs on them with the same gains,
seed, noise and initial weights as the built-in experiments (docs/own_system.md).

Metrics are the two-link ones (SPEC §8) in the plant's own units: ``‖e‖`` RMS over the steady-state
window (not converted to degrees), ``‖u‖`` RMS over the whole run, the on-trajectory function error and
the final test-set function error.  The table and the figure are the two-link ones without the paper's
columns (:func:`lbdnn.experiments.two_link.table`, :func:`lbdnn.experiments.two_link.figures`).
"""
from __future__ import annotations

from pathlib import Path

from ..config import ExperimentConfig, load_plant
from ..metrics import rms_norm, steady_start, two_link_metrics, window_mask
from . import two_link

METRIC_KEYS = ("e_rms", "u_rms", "f_err_traj", "f_err_test")
HEADERS = ("‖e‖ RMS", "‖u‖ RMS", "on-traj. f err", "test-set f err")
#: each metric's name (in the plant's own units), for tables over seeds.
METRIC_LABELS = dict(zip(METRIC_KEYS, (h + " (plant units)" for h in HEADERS)))
PAPER: dict = {}


def _name(cfg: ExperimentConfig) -> str:
    plant = load_plant(cfg.plant)
    return getattr(plant, "name", None) or type(plant).__name__


def metrics(res, cfg: ExperimentConfig, ctrl) -> dict:
    ss = steady_start(cfg.sim.duration, cfg.metrics.steady_start)
    out = two_link_metrics(res, ss)
    out.pop("e_rms_deg")
    return {"e_rms": rms_norm(res.e[window_mask(res.t, ss)]), **out}


def table(cfg: ExperimentConfig, methods: dict) -> str:
    return two_link.table(cfg, methods, paper=None, keys=METRIC_KEYS, headers=HEADERS,
                          system=f"Custom system `{_name(cfg)}` ({cfg.plant})")


def figures(cfg: ExperimentConfig, results: dict, out: Path, opts=None) -> list[Path]:
    """``figure.png``/``.pdf``: tracking-error and input norms with a zoomed inset, and the test-set error."""
    return two_link.figures(cfg, results, Path(out), title=f"{_name(cfg)} — preset {cfg.preset}, seed {cfg.seed}",
                            degrees=False, u_label="‖u‖", f_unit="plant units", stem="figure", opts=opts)
