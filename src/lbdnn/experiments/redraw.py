"""``lbdnn plot DIR``: redraw the figures of any folder lbdnn writes, without rerunning anything.

What the folder holds decides what is drawn:

- a run of ``lbdnn run NAME|FILE.toml`` (``metrics.json`` with the settings, ``<method>.npz``): the
  experiment's own figures (its registry entry's ``figures``: Figure 1, or Figures 2, 3 and the 3-D
  view, the Panda's joints; the diagnostics);
- a folder of ``<method>.npz`` logs without ``metrics.json`` (a fault case of ``lbdnn run faults``): the
  same figures, the settings read from the logs;
- a folder of the sweep engine (``sweep.json``, ``runs/``: ``--seeds N``, ``lbdnn sweep``, ``lbdnn run
  ablation``, ``lbdnn run outage``): the cross-seed figures ``seeds`` and ``seeds_metrics``
  (:mod:`lbdnn.seed_figures`), plus ``ablation.png`` or ``outage.png`` for those studies;
- the folder of ``lbdnn run faults``: every fault case's figures in its sub-folder, ``faults`` and
  ``faults_metrics``.

A missing folder, or one lbdnn did not write, is an error saying so (exit 2).  The command line
(``--methods``, ``--yscale``, ``--tmin/--tmax``, ``--format``, ``--dpi``, ``--out``) is in :mod:`lbdnn.cli`.
"""
from __future__ import annotations

import dataclasses
import json
import zipfile
import zlib
from pathlib import Path

from ..errors import InputError
from ..figure_options import DEFAULT
from ..folder_lock import locked_folder
from ..limits import check_file_size
from ..results import SimulationResult
from ..seed_figures import faults_figures, load_trace, seed_figures
from ..sweep import read_record
from .ablation import ablation_figure
from .load import from_saved_dict
from .outage import figure as outage_figure
from .registry import get_experiment
from .sweeps import aggregate, experiment_info, seed_panels

#: what a truncated, corrupted or foreign .npz raises from numpy's loader
_NPZ_ERRORS = (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, zlib.error)


def _read_json(path: Path) -> dict:
    check_file_size(path, "results file")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:   # ValueError: invalid JSON or not UTF-8
        raise InputError(f"{path}: cannot read: {type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: not a file lbdnn wrote")
    return data


def _read_log(log: Path) -> SimulationResult:
    try:
        return SimulationResult.from_npz(log)
    except _NPZ_ERRORS as exc:
        raise InputError(f"{log}: cannot read the log (truncated or not an lbdnn log?): "
                         f"{type(exc).__name__}: {exc}") from None


def _load_logs(run_dir: Path, methods) -> dict:
    results = {}
    for method in methods:
        log = run_dir / f"{method}.npz"
        check_file_size(log, "log")
        results[method] = _read_log(log) if log.is_file() else None
    return results


def load_run(run_dir):
    """``(cfg, results)`` of the run saved in ``run_dir``: settings from ``metrics.json`` (or, without it, from
    the logs' own provenance), logs from ``<method>.npz``.  A method without a log (it diverged) maps to ``None``."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"no such folder: {run_dir}")
    meta = run_dir / "metrics.json"
    if meta.is_file():
        summary = _read_json(meta)
        if "config" not in summary:
            raise InputError(f"{meta}: not the metrics.json of a single run of `lbdnn run`")
        cfg = from_saved_dict(summary)
        return cfg, _load_logs(run_dir, cfg.methods)
    logs = sorted(run_dir.glob("*.npz"))
    if not logs:
        raise InputError(f"{run_dir} holds neither metrics.json nor <method>.npz logs: not a folder lbdnn wrote")
    first = _read_log(logs[0])
    if not first.settings:
        raise InputError(f"{logs[0]} records no settings (written before lbdnn saved them): cannot redraw")
    cfg = dataclasses.replace(from_saved_dict(first.settings), methods=tuple(p.stem for p in logs))
    return cfg, _load_logs(run_dir, cfg.methods)


def _single(run_dir, out, opts) -> list[Path]:
    cfg, results = load_run(run_dir)
    ends = [float(r.t[-1]) for r in results.values() if r is not None and getattr(r, "t", None) is not None and len(r.t)]
    if ends:
        opts.check_window(max(ends))
    out.mkdir(parents=True, exist_ok=True)
    return list(get_experiment(cfg.experiment).figures(cfg, results, out, opts=opts) or [])


def _read_trace(path: Path) -> dict | None:
    """A sweep run's saved time series (``None`` where the run kept none), its arrays checked against its
    times — or an :class:`InputError` naming the file (a truncated or foreign file, a series of another length)."""
    if not path.is_file():
        return None
    check_file_size(path, "trace")
    try:
        tr = load_trace(path, errors=())
    except _NPZ_ERRORS as exc:
        raise InputError(f"{path}: cannot read the run's time series (truncated or not an lbdnn trace?): "
                         f"{type(exc).__name__}: {exc}") from None
    t = tr.get("t")
    if t is None or t.ndim != 1:
        raise InputError(f"{path}: not an lbdnn trace (no 1-D time series t)")
    if "test_err" in tr and "test_t" not in tr:
        raise InputError(f"{path}: holds test_err without its times test_t")
    for key, times in (("e", t), ("u", t), ("test_err", tr.get("test_t"))):
        a = tr.get(key)
        if a is None and key != "test_err":
            raise InputError(f"{path}: not an lbdnn trace (no {key})")
        if a is None:
            continue
        ndim = 1 if key == "test_err" else 2
        if a.ndim != ndim or a.shape[0] != times.shape[0]:
            raise InputError(f"{path}: {key} has shape {a.shape}, not {'(N,)' if ndim == 1 else '(N, columns)'} "
                             f"with N = {times.shape[0]} samples")
    return tr


def _sweep(run_dir: Path, out: Path, opts) -> list[Path]:
    records = [rec for p in sorted((run_dir / "runs").glob("*.json")) if (rec := read_record(p)) is not None]
    # only the runs of the sweep that wrote the folder last (its sweep.json): an earlier sweep's stay in runs/
    # for a later resume, but are not this sweep's results
    index = _read_json(run_dir / "sweep.json") if (run_dir / "sweep.json").is_file() else {}
    keys = None
    if "runs" in index:
        listed = index["runs"]
        if not (isinstance(listed, list) and all(isinstance(r, dict) and isinstance(r.get("key"), str) for r in listed)):
            raise InputError(f"{run_dir / 'sweep.json'}: its runs must be a list of {{\"key\": \"…\"}} tables: not a "
                             "file lbdnn wrote")
        keys = {r["key"] for r in listed}
    if keys is not None:
        records = [rec for rec in records if rec.get("key") in keys]
    if not records:
        raise InputError(f"{run_dir}/runs holds no finished run{' of its last sweep' * (keys is not None)}: "
                         "nothing to draw")
    agg = aggregate(records)
    traces = {}
    for rec in records:
        tr = _read_trace(run_dir / "runs" / f"{rec['key']}.npz")
        if tr is not None:
            traces[rec["key"]] = tr
    meta = _read_json(run_dir / "metrics.json") if (run_dir / "metrics.json").is_file() else {}
    out.mkdir(parents=True, exist_ok=True)
    title = {"outage": "UUV outage study", }.get(meta.get("experiment"), "")
    if "ablation" in meta:
        title = "Table II ablation, two-link"
    paths = seed_figures(agg, out, traces, opts, title=title, info=experiment_info, panels=seed_panels)
    if "ablation" in meta and meta["ablation"]:
        paths.append(ablation_figure(meta["ablation"], out))
    if meta.get("experiment") == "outage":
        paths += outage_figure(meta, out, from_saved_dict(meta["config"]))
    return paths


def _faults(run_dir: Path, out: Path, summary: dict, opts) -> list[Path]:
    paths, results = [], {}
    for case in summary.get("faults", {}):
        sub = run_dir / case
        if not sub.is_dir():
            continue
        paths += _single(sub, out / case, opts)
        results[case] = load_run(sub)[1]
    out.mkdir(parents=True, exist_ok=True)
    return paths + faults_figures(summary, results, out, opts)


def redraw(run_dir, out=None, opts=None) -> list[Path]:
    """Redraw the figures of the folder ``run_dir`` into ``out`` (default ``run_dir``) with ``opts``
    (:class:`lbdnn.figure_options.FigureOptions`); returns their paths."""
    opts = opts or DEFAULT
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise InputError(f"no such folder: {run_dir}")
    if not run_dir.is_dir():
        raise InputError(f"{run_dir} is a file; give the folder lbdnn wrote")
    with locked_folder(out or run_dir) as out:   # checked and held: no run writes there meanwhile
        if (run_dir / "sweep.json").is_file():
            if not (run_dir / "runs").is_dir():
                raise InputError(f"{run_dir} is a sweep's folder (sweep.json) without its runs/ folder: no run to draw")
            return _sweep(run_dir, out, opts)
        meta = run_dir / "metrics.json"
        if meta.is_file():
            summary = _read_json(meta)
            if summary.get("experiment") == "faults":
                return _faults(run_dir, out, summary, opts)
        return _single(run_dir, out, opts)
