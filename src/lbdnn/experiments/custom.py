"""Your own system: any plant and reference given in the settings (``experiment = "custom"``).

The plant (a :class:`lbdnn.plants.Plant` subclass) and the reference (a
:class:`lbdnn.references.Reference` subclass) are named by ``plant`` and ``reference`` as
``"module:Class"`` or ``"path/to/file.py:Class"``; every method runs on them with the same gains,
seed, noise and initial weights as the built-in experiments (docs/own_system.md).  This module is
the only one that imports the user's code (:func:`load_plant`, :func:`load_reference`).

Metrics are the two-link ones in the plant's own units: ``‖e‖`` RMS over the steady-state
window (not converted to degrees), ``‖u‖`` RMS over the whole run, the on-trajectory function error and
the final test-set function error.  The table and the figure are the two-link ones without the paper's
columns (:func:`lbdnn.experiments.two_link.table`, :func:`lbdnn.experiments.two_link.figures`).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from .. import presets
from ..config import ExperimentConfig
from ..errors import SettingsError
from ..metrics import rms_norm, steady_start, two_link_metrics, window_mask
from ..plants.base import Plant
from ..references import Reference
from ..registries import did_you_mean
from . import two_link

METRIC_KEYS = ("e_rms", "u_rms", "f_err_traj", "f_err_test")
HEADERS = ("‖e‖ RMS", "‖u‖ RMS", "on-traj. f err", "test-set f err")
#: each metric's name (in the plant's own units), for tables over seeds.
METRIC_LABELS = dict(zip(METRIC_KEYS, (h + " (plant units)" for h in HEADERS)))
PAPER: dict = {}

#: What a custom settings file must give (the message when it does not).
REQUIRED = {
    "plant": "required for experiment = \"custom\": \"module:Class\" or \"path/to/file.py:Class\"",
    "reference": "required for experiment = \"custom\": \"module:Class\" or \"path/to/file.py:Class\"",
    "x0": "required for experiment = \"custom\" (one entry per coordinate of the plant)",
    "xd0": "required for experiment = \"custom\" (one entry per coordinate of the plant)",
}

#: Why ``preset("custom")`` has no answer.
PRESET_HINT = ("a custom experiment is defined by a settings file: experiment = \"custom\", plant = \"file.py:Class\", "
               "reference = \"file.py:Class\", x0, xd0 (docs/own_system.md)")


def preset(name: str) -> ExperimentConfig:
    """The base of a custom settings file: the two-link preset ``name``'s gains and settings."""
    return replace(presets.two_link(name), experiment="custom")


def build_plant(cfg: ExperimentConfig) -> Plant:
    return load_plant(cfg.plant)


def build_reference(cfg: ExperimentConfig) -> Reference:
    return load_reference(cfg.reference)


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


# ----------------------------------------------------------------------------- the user's code

def is_file_spec(spec: str) -> bool:
    file = spec.rpartition(":")[0]
    return file.endswith(".py") or "/" in file or "\\" in file


_FILE_MODULES: dict = {}


def load_object(spec, field: str):
    """The object named by ``"module:Name"`` or ``"path/to/file.py:Name"`` (a file is imported by path)."""
    import importlib
    import importlib.util
    import sys

    if not isinstance(spec, str) or ":" not in spec:
        raise SettingsError(field, f"must be \"module:Class\" or \"path/to/file.py:Class\", got {spec!r}")
    where, _, name = spec.rpartition(":")
    if not where or not name.isidentifier():
        raise SettingsError(field, f"must be \"module:Class\" or \"path/to/file.py:Class\", got {spec!r}")
    if is_file_spec(spec):
        file = Path(where).resolve()
        if not file.is_file():
            raise SettingsError(field, f"no such file: {where}")
        key = (str(file), file.stat().st_mtime_ns)
        module = _FILE_MODULES.get(key)
        if module is None:
            mod_name = f"lbdnn_user_{file.stem}_{abs(hash(str(file)))}"
            try:
                ispec = importlib.util.spec_from_file_location(mod_name, file)
                module = importlib.util.module_from_spec(ispec)
                sys.modules[mod_name] = module   # dataclasses and pickling look the module up by name
                saved, sys.dont_write_bytecode = sys.dont_write_bytecode, True   # no __pycache__ beside the user's file
                try:
                    ispec.loader.exec_module(module)
                finally:
                    sys.dont_write_bytecode = saved
            except Exception as exc:
                sys.modules.pop(mod_name, None)
                raise SettingsError(field, f"cannot import {where}: {type(exc).__name__}: {exc}") from None
            _FILE_MODULES[key] = module
    else:
        try:
            module = importlib.import_module(where)
        except Exception as exc:
            raise SettingsError(field, f"cannot import module {where!r}: {type(exc).__name__}: {exc}") from None
    try:
        return getattr(module, name)
    except AttributeError:
        names = [k for k in vars(module) if not k.startswith("_")]
        raise SettingsError(field, f"{where} has no {name!r}" + did_you_mean(name, names)) from None


def _instance(spec, field: str, base, what: str):
    cls = load_object(spec, field)
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise SettingsError(field, f"{spec} must be a subclass of {what}, got {cls!r}")
    if getattr(cls, "__abstractmethods__", None):
        raise SettingsError(field, f"{spec} does not implement {', '.join(sorted(cls.__abstractmethods__))}")
    try:
        return cls()
    except Exception as exc:
        raise SettingsError(field, f"cannot construct {spec}() with no arguments: {type(exc).__name__}: {exc}") from None


def load_plant(spec):
    """A fresh instance of the plant class named by ``spec`` (checked: a Plant with integer n, m ≥ 1)."""
    plant = _instance(spec, "plant", Plant, "lbdnn.plants.Plant")
    for attr in ("n", "m"):
        v = getattr(plant, attr, None)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise SettingsError("plant", f"{spec}: attribute {attr} must be a positive integer, got {v!r}")
    return plant


def check_plant(plant, spec, x0, xd0) -> None:
    """Evaluate a user plant once, at ``(x0, ẋ0)``: ``dynamics`` must run and give a finite ``f`` of ``n`` and
    a finite ``g`` of ``n × m`` entries (caught here, at load, rather than as a reshape error mid-run)."""
    import numpy as np

    from ..plants.ops import NUMPY

    n, m = plant.n, plant.m
    try:
        f, g = plant.dynamics(np.asarray(x0, dtype=float), np.asarray(xd0, dtype=float), NUMPY)
        f = np.asarray(f, dtype=float)
        g = np.asarray(g, dtype=float)
    except Exception as exc:  # noqa: BLE001 - the user's code: any failure is a settings error naming it
        raise SettingsError("plant", f"{spec}: dynamics(x0, xd0) failed: {type(exc).__name__}: {exc}") from None
    if f.size != n or f.ndim > 2 or (f.ndim == 2 and 1 not in f.shape):
        raise SettingsError("plant", f"{spec}: dynamics must return f with n = {n} entries, got shape {f.shape}")
    if g.size != n * m or not (g.shape == (n, m) or (g.ndim <= 1 and min(n, m) == 1)):
        raise SettingsError("plant", f"{spec}: dynamics must return g of shape (n, m) = ({n}, {m}), got {g.shape}")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(g))):
        raise SettingsError("plant", f"{spec}: dynamics(x0, xd0) is not finite: f = {f.ravel().tolist()}, "
                            f"g = {g.tolist()}")


def load_reference(spec):
    """A fresh instance of the reference class named by ``spec`` (a ``lbdnn.references.Reference``)."""
    return _instance(spec, "reference", Reference, "lbdnn.references.Reference")
