"""Sweeps of experiments: sweep files, the runs of a configuration, and the executor of one run.

A sweep file has a ``[base]`` table (ordinary settings, as :func:`lbdnn.experiments.from_dict` accepts)
and either a ``[grid]`` table mapping dotted setting paths to lists of values, or a ``runs = [...]`` list
of override tables (or both: every override table × every grid point)::

    [base]
    experiment = "two-link"
    sim = { duration = 20.0 }
    [grid]
    "network.neurons" = [3, 5]
    seed = [0, 1, 2]
    methods = [["composite"], ["tracking"]]

Every combination is one configuration; a configuration with several methods is split into one *run*
per method (:func:`runs_from_config`), identified by the SHA-256 of its full canonical settings (every
field, after the preset and the overrides are applied) and of its plant and reference files' content
(a custom experiment's files travel with the run, so a Dask worker needs no copy of them).  :func:`run_sweep` is the sweep engine
(:func:`lbdnn.sweep.run_sweep`) with :func:`execute_run`, which simulates one run, as its executor.
"""
from __future__ import annotations

import copy
import itertools
import json
import math
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from threadpoolctl import threadpool_limits

from .. import seed_table
from .. import sweep as engine
from ..config import read_toml
from ..errors import LbdnnError, SettingsError
from ..io import atomic_write_text
from ..limits import check_count, check_run_resources, check_sweep_resources, estimate_work
from ..provenance import overrides
from ..seed_figures import compact_trace
from ..sweep import Run, jsonable, run_key, sha256_hex
from .custom import is_file_spec
from .load import from_dict, resolve_file_specs
from .registry import EXPERIMENTS, base_settings
from .runner import run_method

SWEEP_KEYS = ("base", "grid", "runs")


def _sources(cfg) -> dict:
    """``path → text`` of the plant/reference files a run's settings name (``"file.py:Class"`` specs)."""
    out = {}
    for spec in (cfg.plant, cfg.reference):
        if isinstance(spec, str) and is_file_spec(spec):
            path = str(Path(spec.rpartition(":")[0]).resolve())
            try:
                out[path] = Path(path).read_text()
            except (OSError, UnicodeDecodeError) as exc:
                raise SettingsError("plant" if spec == cfg.plant else "reference", f"cannot read {path}: {exc}") from None
    return out


def runs_from_config(cfg) -> list[Run]:
    """Split an :class:`~lbdnn.config.ExperimentConfig` into one :class:`Run` per method."""
    sources = _sources(cfg)
    out = []
    for m in cfg.methods:
        settings = jsonable(replace(cfg, methods=(m,)).to_dict())
        out.append(Run(run_key(settings, sources), settings, sources))
    return out


def _set_path(d: dict, path: str, value, where: str) -> None:
    parts = path.split(".")
    if not all(parts):
        raise SettingsError(where, f"bad setting path {path!r}")
    node = d
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise SettingsError(where, f"{path!r}: {p!r} is not a table of settings")
        node = nxt
    node[parts[-1]] = copy.deepcopy(value)


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def expand(spec: dict) -> list[Run]:
    """A sweep mapping (``base``, ``grid`` and/or ``runs``) → the list of distinct runs, in grid order."""
    if not isinstance(spec, dict):
        raise SettingsError("<sweep>", f"must be a table, got {type(spec).__name__}")
    unknown = [k for k in spec if k not in SWEEP_KEYS]
    if unknown:
        raise SettingsError(unknown[0], f"unknown sweep table; a sweep file holds {', '.join(SWEEP_KEYS)}")
    base = spec.get("base", {})
    if not isinstance(base, dict):
        raise SettingsError("base", "must be a table of settings")
    grid = spec.get("grid", {})
    if not isinstance(grid, dict):
        raise SettingsError("grid", "must be a table mapping setting paths to lists of values")
    for path, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SettingsError(f"grid.{path}", f"must be a non-empty list of values, got {values!r}")
    overrides = spec.get("runs", [{}])
    if not isinstance(overrides, list) or not overrides or not all(isinstance(o, dict) for o in overrides):
        raise SettingsError("runs", "must be a non-empty list of override tables")
    paths = list(grid)
    check_count("grid", len(overrides) * math.prod(len(grid[p]) for p in paths), "runs",
                "sweep points (override tables × grid points)")
    runs, seen = [], set()
    for i, over in enumerate(overrides):
        for combo in itertools.product(*(grid[p] for p in paths)):
            data = _merge(base, over)
            label = f"runs[{i}]"
            for p, v in zip(paths, combo):
                _set_path(data, p, v, f"grid.{p}")
            try:
                cfg = from_dict(data)
            except SettingsError as exc:
                where = ([label] if "runs" in spec else []) + [f"{p} = {json.dumps(v)}" for p, v in zip(paths, combo)]
                msg = str(exc)[len(exc.field) + 2:]
                raise SettingsError(exc.field, f"{msg} (sweep point: {', '.join(where) or 'base'})") from None
            for run in runs_from_config(cfg):
                if run.key not in seen:
                    seen.add(run.key)
                    runs.append(run)
    return runs


def load_sweep(path) -> list[Run]:
    """Runs of a sweep TOML file; a relative ``plant``/``reference`` file path is relative to the sweep file."""
    spec = read_toml(path, "sweep file")
    folder = Path(path).parent
    if isinstance(spec.get("base"), dict):
        spec["base"] = resolve_file_specs(spec["base"], folder)
    if isinstance(spec.get("runs"), list):
        spec["runs"] = [resolve_file_specs(o, folder) if isinstance(o, dict) else o for o in spec["runs"]]
    grid = spec.get("grid")
    if isinstance(grid, dict):
        for key in ("plant", "reference"):
            if isinstance(grid.get(key), list):
                grid[key] = [resolve_file_specs({key: v}, folder)[key] for v in grid[key]]
    return expand(spec)


# ----------------------------------------------------------------------------- one run (any executor)

def _materialize(settings: dict, sources: dict) -> dict:
    """``settings`` with each source file that is missing here, or differs, replaced by a copy of the run's
    own text in a content-addressed folder (what a Dask worker on another machine or folder needs)."""
    settings = copy.deepcopy(settings)
    for key in ("plant", "reference"):
        spec = settings.get(key)
        if not isinstance(spec, str):
            continue
        file, _, name = spec.rpartition(":")
        text = sources.get(file)
        if text is None:
            continue
        try:
            same = Path(file).read_text() == text
        except (OSError, UnicodeDecodeError):
            same = False
        if not same:
            folder = Path(tempfile.gettempdir()) / "lbdnn-sources" / sha256_hex(text)[:32]
            copy_path = folder / Path(file).name
            if not copy_path.is_file():
                atomic_write_text(copy_path, text)
            settings[key] = f"{copy_path}:{name}"
    return settings


def execute_run(settings: dict, sources: dict | None = None) -> dict:
    """Compute one run from its settings (and its plant/reference sources), with one BLAS thread; returns
    metrics and timing.  A method that fails raises :class:`~lbdnn.errors.LbdnnError` (reported by the
    sweep, not written, retried by the next sweep).

    This is the only function any executor calls, so every executor gives the same numbers.
    """
    cfg = from_dict(_materialize(settings, sources) if sources else settings)
    check_run_resources(cfg)
    (method,) = cfg.methods
    with threadpool_limits(limits=1):
        t0 = time.perf_counter()
        res, met = run_method(cfg, method)
        wall = time.perf_counter() - t0
    if met.get("failed"):
        raise LbdnnError(met["error"])
    met = dict(met)
    met.pop("wall_s", None)      # timing is not a result: kept apart so results compare bit for bit
    return {"metrics": jsonable(met), "wall_s": round(wall, 3),
            "worker": {"host": os.uname().nodename, "pid": os.getpid()},
            "trace": None if res is None else compact_trace(res)}


# ----------------------------------------------------------------------------- tables over seeds

def experiment_info(experiment: str):
    """``(metric keys, metric labels, paper values)`` of a registered experiment; empty for an unknown one."""
    rec = EXPERIMENTS.get(experiment)
    if rec is None:
        return (), {}, {}
    return tuple(rec.metric_keys), dict(rec.metric_labels), dict(rec.paper)


def seed_panels(experiment: str):
    """The time panels of a registered experiment's figures over seeds (empty for an unknown one)."""
    rec = EXPERIMENTS.get(experiment)
    return tuple(rec.seed_panels) if rec is not None else ()


def annotate(settings: dict) -> dict:
    """A group's experiment, what its settings changed from their preset, and whether the paper's numbers apply."""
    exp = settings.get("experiment")
    rec = EXPERIMENTS.get(exp)
    base = None
    if rec is not None and not rec.preset_hint:
        try:
            base = base_settings(exp, settings.get("preset", "paper")).to_dict()
        except SettingsError:
            base = None
    ov = overrides(settings, base) if base is not None else None
    # the paper's column only for an experiment with the paper's numbers (the Panda has presets, no paper numbers)
    return {"experiment": exp, "overrides": ov, "paper_comparable": ov == [] and bool(rec is not None and rec.paper)}


def aggregate(records) -> dict:
    """:func:`lbdnn.sweep.aggregate` with each group's experiment and changes from its preset (:func:`annotate`)."""
    return engine.aggregate(records, annotate=annotate)


def table_md(agg: dict) -> str:
    """The table over seeds of ``agg`` with the experiment's metric labels and the paper's column where it applies."""
    return seed_table.table_md(agg, info=experiment_info)


def write_aggregate(records, out, expected: int | None = None, failed: dict | None = None) -> dict:
    """:func:`lbdnn.sweep.write_aggregate` with the experiments' annotations and table (``expected``: runs in the
    sweep; ``failed``: run key → error)."""
    return engine.write_aggregate(records, out, expected, failed, annotate=annotate, info=experiment_info)


def run_sweep(runs, out, workers: int | None = None, dask: str | None = None, progress: bool = True,
              echo=print, report=None, wait: bool = False) -> dict:
    """:func:`lbdnn.sweep.run_sweep` of ``runs`` with :func:`execute_run` (each run simulated from its settings),
    the memory of the pending runs checked first (:func:`lbdnn.limits.check_sweep_resources`), the longest
    first by :func:`lbdnn.limits.estimate_work`.

    ``workers``, ``dask``, ``progress``, ``echo``, ``wait``: as there; ``report(records, out)`` writes the
    results (default :func:`write_aggregate`).
    """
    return engine.run_sweep(runs, out, workers=workers, dask=dask, progress=progress, echo=echo, report=report,
                            wait=wait, execute=execute_run, check=check_sweep_resources, annotate=annotate,
                            info=experiment_info, cost=estimate_work)
