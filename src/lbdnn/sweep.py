"""The sweep engine: run a function over many runs, in parallel and resumably.

A :class:`Run` is one set of settings (plain JSON data) identified by the SHA-256 of its canonical
JSON (and of the content of the source files that travel with it, :func:`run_key`), so the same run is
never computed twice, whichever sweep asks for it.  :func:`run_sweep` calls an ``execute(settings,
sources)`` function for each run not yet done and writes each finished run atomically, as soon as it
finishes, to ``DIR/runs/<sha256>.json`` with its settings, metrics, the lbdnn version and a checksum of
its own content; a file that fails any check (partial, corrupted, for another run) is recomputed, never
read.  Beside it, ``DIR/runs/<sha256>.npz`` keeps the run's time series when the executor returns one
(``trace``).  The aggregate goes to ``DIR/metrics.json`` and ``DIR/table.md`` (mean ± std and a 95 %
bootstrap interval of the mean per metric, per group of runs that differ only by seed;
:mod:`lbdnn.seed_table`), or to whatever ``report(records, out)`` the caller passes.

Executors: a local :class:`concurrent.futures.ProcessPoolExecutor` (default; workers pinned to one BLAS
thread with threadpoolctl), or Dask distributed (``dask="tcp://host:port"`` for an existing scheduler,
``dask="local"`` for a :class:`distributed.LocalCluster` on 127.0.0.1).  Every executor calls the same
function on the same settings, so results agree bit for bit.

The engine knows nothing of experiments: sweep files, the runs of a configuration and the executor
that simulates one run are :mod:`lbdnn.experiments.sweeps` (docs/sweeps.md)::

    from lbdnn.experiments.sweeps import expand, run_sweep
    runs = expand({"base": {...}, "grid": {"seed": [0, 1]}})
    summary = run_sweep(runs, "out/sweep", workers=2)            # or dask="local"
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ._version import __version__
from .errors import LbdnnError, SettingsError
from .folder_lock import locked_folder
from .io import atomic_save_npz, atomic_write_json, atomic_write_text
from .provenance import flatten
from .seed_table import fmt, fmt_stat, stats, table_md  # noqa: F401 - the aggregate's statistics and table

FORMAT = "lbdnn-sweep-run/1"


# ----------------------------------------------------------------------------- canonical settings

def jsonable(obj):
    """Plain JSON types only: tuples → lists, non-finite floats → strings ("inf", "-inf", "nan")."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        if math.isfinite(obj):
            return obj
        return "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    try:  # numpy scalars
        return jsonable(obj.item())
    except AttributeError:
        raise TypeError(f"not JSON serializable: {type(obj).__name__}") from None


def canonical_json(obj) -> str:
    """Deterministic JSON text: sorted keys, no whitespace, no NaN/inf literals."""
    return json.dumps(jsonable(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def sha256_hex(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class Run:
    """One method of one configuration."""

    key: str
    """SHA-256 of the run's identity (:func:`run_key`); the result file's name."""
    settings: dict
    """The full settings (``cfg.to_dict()`` in JSON types) with ``methods = [method]``."""
    sources: dict = field(default_factory=dict)
    """A custom run's plant and reference files: absolute path → source text.  They travel with the run
    (a Dask worker needs no copy of them) and their content is part of the key."""

    @property
    def method(self) -> str:
        return self.settings["methods"][0]

    @property
    def seed(self) -> int:
        return self.settings["seed"]


def run_key(settings: dict, sources: dict | None = None) -> str:
    """A run's key: the SHA-256 of its canonical settings, and of its source files' content when it has any
    (two plant files of the same name in different folders, or an edited one, never share results)."""
    if not sources:
        return sha256_hex(canonical_json(settings))
    digests = {path: sha256_hex(text) for path, text in sources.items()}
    return sha256_hex(canonical_json({"settings": settings, "sources": digests}))


def _checksum(record: dict) -> str:
    return sha256_hex(canonical_json({k: v for k, v in record.items() if k != "checksum"}))


def make_record(run: Run, output: dict) -> dict:
    rec = {"format": FORMAT, "key": run.key, "lbdnn_version": __version__, "method": run.method,
           "settings": run.settings, "metrics": output["metrics"],
           **({"sources": {p: sha256_hex(t) for p, t in run.sources.items()}} if run.sources else {}), "wall_s": output.get("wall_s"),
           "worker": output.get("worker"),
           "finished_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    rec = jsonable(rec)
    rec["checksum"] = _checksum(rec)
    return rec


def run_path(out, key: str) -> Path:
    return Path(out) / "runs" / f"{key}.json"


def read_record(path, run: Run | None = None) -> dict | None:
    """The record at ``path`` if it is complete and intact (and for ``run``), else ``None``."""
    try:
        rec = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(rec, dict) or rec.get("format") != FORMAT or not isinstance(rec.get("settings"), dict):
        return None
    if rec.get("checksum") != _checksum(rec):
        return None
    sources = rec.get("sources")
    digests = sources if isinstance(sources, dict) else {}
    expected = (sha256_hex(canonical_json(rec["settings"])) if not digests else
                sha256_hex(canonical_json({"settings": rec["settings"], "sources": digests})))
    if expected != rec.get("key"):
        return None
    if run is not None and rec["key"] != run.key:
        return None
    if not isinstance(rec.get("metrics"), dict):
        return None
    return rec


# ----------------------------------------------------------------------------- executors

def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(0.5)
        if os.getppid() != parent_pid:
            os._exit(3)   # the sweep was killed: do not linger as an orphan


def _worker_init(parent_pid: int, compile_notice: bool = False) -> None:
    import signal

    from . import jit

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the sweep's to handle
    if compile_notice:   # the parent tells of compiling (the CLI, unless --no-progress): so do its workers
        jit.compile_notice = jit.print_compile_notice
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="lbdnn-parent-watch").start()


def _parent_notices() -> bool:
    from . import jit

    return jit.compile_notice is not None


def _iter_pool(execute, pending, workers):
    """Yield (run, output, exception) as runs finish on a local process pool."""
    import concurrent.futures as cf
    import multiprocessing as mp

    if workers == 0:   # in this process (debugging); Ctrl-C still interrupts
        for run in pending:
            try:
                output = execute(run.settings, run.sources)
            except Exception as exc:  # noqa: BLE001 - reported per run
                yield run, None, exc
            else:
                yield run, output, None
        return
    ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                initializer=_worker_init, initargs=(os.getpid(), _parent_notices()))
    finished = False
    try:
        futures = {ex.submit(execute, run.settings, run.sources): run for run in pending}
        for f in cf.as_completed(futures):
            exc = f.exception()
            if isinstance(exc, cf.process.BrokenProcessPool):
                raise LbdnnError(
                    "the sweep's worker processes died (BrokenProcessPool). Workers are started with 'spawn' and "
                    "import the calling script again: a script that calls run_sweep must do so under "
                    "`if __name__ == \"__main__\":` (docs/sweeps.md), or pass workers=0. Otherwise a worker was "
                    "killed (out of memory?); results finished so far are kept.") from None
            yield futures[f], (None if exc else f.result()), exc
        finished = True
    finally:
        if not finished:   # interrupted: do not wait for runs in progress (their results would be dropped)
            for proc in list((getattr(ex, "_processes", None) or {}).values()):
                proc.terminate()
        ex.shutdown(wait=finished, cancel_futures=True)


#: the Dask schemes a scheduler address may name (``udp://`` and the like are no Dask transports)
DASK_SCHEMES = ("tcp", "tls", "inproc", "ws", "wss", "ucx")


def check_dask_address(address) -> None:
    """Refuse a ``--dask`` value that is neither ``"local"`` nor a scheduler address (``tcp://host:port``, or
    ``host:port``), naming it — before a sweep starts, not as a ``ValueError`` of the client's."""
    if address == "local":
        return
    if not isinstance(address, str) or not address.strip():
        raise SettingsError("--dask", f"must be 'local' or a scheduler address (tcp://host:port), got {address!r}")
    try:
        from distributed.comm import parse_address
        from distributed.comm.addressing import parse_host_port
    except ImportError:
        return          # refused with its own message where the sweep needs distributed
    try:
        scheme, location = parse_address(address)
        if scheme not in DASK_SCHEMES:
            raise ValueError(f"{scheme}:// is not a Dask transport ({', '.join(DASK_SCHEMES)})")
        if scheme in ("tcp", "tls", "ws", "wss"):
            parse_host_port(location)
    except (ValueError, TypeError) as exc:
        raise SettingsError("--dask", f"{address!r} is not a scheduler address ({exc}); give tcp://host:port or "
                            "'local'") from None


def _iter_dask(execute, pending, workers, address):
    """Yield (run, output, exception) as runs finish on a Dask cluster."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SettingsError("--dask", "needs dask[distributed]: pip install 'lbdnn[dask]'") from None
    cluster = None
    if address == "local":
        cluster = LocalCluster(n_workers=workers or 1, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, worker_dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(address, timeout="20s")
        except OSError as exc:
            raise SettingsError("--dask", f"cannot reach the Dask scheduler at {address}: {exc}") from None
    futures = {}
    try:
        for run in pending:
            f = client.submit(execute, run.settings, run.sources, key=f"lbdnn-run-{run.key}", pure=False)
            futures[f.key] = (f, run)
        for f in as_completed([f for f, _ in futures.values()]):
            run = futures[f.key][1]
            if f.status == "finished":
                yield run, f.result(), None
            else:
                yield run, None, f.exception()
    finally:
        for f, _ in futures.values():
            f.cancel()
        client.close()
        if cluster is not None:
            cluster.close()


def _clean_tmp(runs_dir: Path) -> None:
    """Temp files of writes cut short by a kill (the atomic writer's ``.<name>.*.tmp``)."""
    for p in runs_dir.glob(".*.tmp"):
        try:
            p.unlink()
        except OSError:
            pass


# ----------------------------------------------------------------------------- the sweep

def run_sweep(runs, out, workers: int | None = None, dask: str | None = None, progress: bool = True,
              echo=print, report=None, wait: bool = False, *, execute, check=None,
              annotate=None, info=None, cost=None) -> dict:
    """Compute every run of ``runs`` not already in ``out/runs/``; write the aggregate; return the summary.

    ``execute(settings, sources) -> {"metrics": ..., "wall_s": ..., "worker": ..., "trace": ...}`` computes
    one run (``trace``, optional: arrays kept as ``runs/<key>.npz``); it must be a module-level function
    (the worker processes import it by name), and raises to report a run that failed.  The engine knows
    nothing else of what it runs (:func:`lbdnn.experiments.sweeps.run_sweep` passes the experiments' own
    executor).  ``check(pending settings, concurrent)``, when given, refuses a sweep before any run starts
    (the experiments check memory, :func:`lbdnn.limits.check_sweep_resources`).
    ``workers``: processes (default: the CPU count; ``0`` runs in this process). ``dask``: ``None``,
    ``"local"`` or a scheduler address. ``progress``: show a progress bar; ``echo``: where the one-line
    reports go (default ``print``). ``report(records, out)`` replaces the default aggregate writer
    (:func:`write_aggregate`, with ``annotate`` and ``info``).  ``cost(settings) -> float``, when given,
    estimates a run's computing time: the pending runs start longest first, so that no long run is left
    for one worker at the end while the others idle (the results do not depend on the order).
    The summary holds ``computed`` (keys computed now), ``reused``, ``recomputed_corrupt`` and ``failed``.
    ``out`` is checked and locked first (one writer per folder; ``wait=True`` waits for another writer
    instead of refusing), and its ``metrics.json``/``table.md`` removed until this sweep's are written,
    so a killed sweep never leaves the aggregate of an earlier one beside its own ``sweep.json``.
    """
    runs = list(runs)
    if len({r.key for r in runs}) != len(runs):
        runs = list({r.key: r for r in runs}.values())
    if workers is None:
        workers = max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))
    if workers < 0:
        raise SettingsError("--workers", f"must be ≥ 0, got {workers}")
    if dask is not None:
        check_dask_address(dask)
    from .limits import check_count

    check_count("--workers", workers, "workers")
    check_count("runs", len(runs), "runs", "runs of one sweep")
    with locked_folder(out, wait=wait) as folder:
        for stale in ("metrics.json", "table.md"):
            (folder / stale).unlink(missing_ok=True)
        runs_dir = folder / "runs"
        runs_dir.mkdir(parents=True, exist_ok=True)
        _clean_tmp(runs_dir)   # safe: no other writer holds this folder
        atomic_write_json(folder / "sweep.json", {"lbdnn_version": __version__,
                                                  "runs": [{"key": r.key, "method": r.method, "seed": r.seed}
                                                           for r in runs]})
        records, pending, corrupt = {}, [], []
        for r in runs:
            p = run_path(folder, r.key)
            rec = read_record(p, r) if p.exists() else None
            if rec is not None:
                records[r.key] = rec
            else:
                if p.exists():
                    corrupt.append(r.key)
                pending.append(r)
        if cost is not None:
            pending.sort(key=lambda r: -cost(r.settings))   # stable: equal estimates keep the sweep's order
        if check is not None:
            local = dask in (None, "local")
            check([r.settings for r in pending], concurrent=(max(1, workers) if local else 1))
        return _compute(execute, runs, folder, records, pending, corrupt, workers, dask, progress, echo, report,
                        annotate, info)


def _compute(execute, runs, out, records, pending, corrupt, workers, dask, progress, echo, report, annotate,
             info) -> dict:
    from tqdm.auto import tqdm

    reused = list(records)
    echo(f"sweep: {len(runs)} runs, {len(reused)} already done, {len(pending)} to run"
         + (f" ({len(corrupt)} unreadable result files to recompute)" if corrupt else "")
         + (f" on Dask ({dask})" if dask else (f" on {workers} worker process{'es' * (workers != 1)}"
                                               if workers else " in this process")))
    computed, failed = [], {}
    t0 = time.perf_counter()
    if pending:
        it = _iter_dask(execute, pending, workers, dask) if dask else _iter_pool(execute, pending, workers)
        bar = tqdm(total=len(runs), initial=len(reused), unit="run", desc="sweep", disable=not progress,
                   dynamic_ncols=True, smoothing=0.1)
        try:
            for run, output, exc in it:
                if exc is not None:
                    failed[run.key] = f"{type(exc).__name__}: {exc}"
                    tqdm.write(f"sweep: run {run.key[:12]} ({run.method}, seed {run.seed}) failed: {failed[run.key]}",
                               file=sys.stderr)
                else:
                    rec = make_record(run, output)
                    if output.get("trace") is not None:   # the time series for the cross-seed figures, first
                        atomic_save_npz(run_path(out, run.key).with_suffix(".npz"), output["trace"])
                    atomic_write_json(run_path(out, run.key), rec)   # as soon as it finishes
                    records[run.key] = rec
                    computed.append(run.key)
                bar.update(1)
        finally:
            bar.close()
            if hasattr(it, "close"):
                it.close()
    wall = time.perf_counter() - t0
    done = [records[r.key] for r in runs if r.key in records]
    if report is None:
        aggregate = write_aggregate(done, out, expected=len(runs), failed=failed, annotate=annotate, info=info)
    else:
        aggregate = report(done, out)
    summary = {"runs": len(runs), "computed": computed, "reused": reused, "recomputed_corrupt": corrupt,
               "failed": failed, "wall_s": round(wall, 2), "workers": workers, "dask": dask,
               "aggregate": aggregate}
    echo(f"sweep: computed {len(computed)}, reused {len(reused)}, failed {len(failed)} in {wall:.1f} s; "
         f"results in {out}/ (runs/, metrics.json, table.md)")
    return summary


# ----------------------------------------------------------------------------- aggregate

def metric_keys(records) -> list[str]:
    keys = []
    for rec in records:
        for k, v in rec["metrics"].items():
            if k not in keys and k != "diverged" and (v is None or (isinstance(v, (int, float))
                                                                    and not isinstance(v, bool))):
                keys.append(k)
    return keys


def group_runs(records) -> tuple[list[str], list[dict]]:
    """Group records that differ only by seed. Returns (the varying setting paths, groups)."""
    flats = [flatten(r["settings"]) for r in records]
    paths = []
    for p in (flats[0] if flats else {}):
        if p == "seed":
            continue
        if len({canonical_json(f.get(p)) for f in flats}) > 1:
            paths.append(p)
    if "methods" not in paths:
        paths.insert(0, "methods")
    groups = {}
    for rec, f in zip(records, flats):
        label = tuple(canonical_json(f.get(p)) for p in paths)
        g = groups.setdefault(label, {"settings": {p: f.get(p) for p in paths}, "records": []})
        g["records"].append(rec)
    return paths, list(groups.values())


def aggregate(records, annotate=None) -> dict:
    """Per group of runs that differ only by seed: seeds, run keys, divergences and statistics per metric.

    ``annotate(settings) -> dict`` adds fields to each group from its first run's settings (the experiments
    add what the run changed from its preset, :func:`lbdnn.experiments.sweeps.aggregate`).
    """
    keys = metric_keys(records)
    paths, groups = group_runs(records)
    out = []
    for g in groups:
        recs = sorted(g["records"], key=lambda r: r["settings"]["seed"])
        out.append({"settings": g["settings"], "seeds": [r["settings"]["seed"] for r in recs],
                    **(annotate(recs[0]["settings"]) if annotate else {}),
                    "keys": [r["key"] for r in recs],
                    "n_diverged": sum(1 for r in recs if r["metrics"].get("diverged")),
                    "metrics": {k: stats([r["metrics"].get(k) for r in recs]) for k in keys}})
    return {"varying": paths, "metric_keys": keys, "groups": out}


def write_aggregate(records, out, expected: int | None = None, failed: dict | None = None, annotate=None,
                    info=None) -> dict:
    """Write ``out/metrics.json`` and ``out/table.md`` of ``records`` (``expected``: the sweep's run count, to mark
    an incomplete one; ``failed``: run key → error of the runs that failed; ``annotate``: as for
    :func:`aggregate`; ``info``: as for :func:`lbdnn.seed_table.table_md`)."""
    agg = aggregate(records, annotate)
    agg = {"lbdnn_version": __version__, "runs_done": len(records), "runs_expected": expected,
           "runs_failed": dict(failed or {}), **agg}
    text = table_md(agg, info)
    if expected is not None and len(records) < expected:
        text += f"\n**Incomplete:** {len(records)} of {expected} runs done; rerun the sweep to finish.\n"
    atomic_write_text(Path(out) / "table.md", text)
    atomic_write_json(Path(out) / "metrics.json", agg)
    return agg
