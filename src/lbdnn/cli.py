"""Command line: ``lbdnn run|sweep|plot|bench`` — every argument parser of the package lives here.

Exit codes: 0 success, 1 a run failed (e.g. diverged), 2 bad usage or settings, 130 interrupted.
A user's mistake never prints a traceback; ``--debug`` shows it.

``lbdnn run TARGET``: a registered experiment (:mod:`lbdnn.experiments.registry`), a study built on
them (``ablation``, ``outage``, ``faults``: :data:`STUDIES`) or a TOML settings file.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from .errors import InputError, LbdnnError, SettingsError
from .experiments.registry import EXPERIMENTS, preset, with_overrides
from .methods import method_names


def _preset_names() -> list[str]:
    return sorted({name for exp in EXPERIMENTS.values() for name in exp.presets})


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lbdnn", description="Composite adaptive Lb-DNN control experiments.")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)
    targets = [e for e in EXPERIMENTS if not EXPERIMENTS[e].preset_hint] + list(STUDIES)
    r = sub.add_parser("run", help=f"run an experiment ({', '.join(targets)}) or a TOML settings file")
    r.add_argument("target", help=f"experiment ({', '.join(targets)}) or path to a .toml settings file "
                                  "(custom plants: docs/own_system.md)")
    per_experiment = "; ".join(f"{name}: {', '.join(exp.presets)}" for name, exp in EXPERIMENTS.items()
                               if not exp.preset_hint)
    r.add_argument("--preset", choices=_preset_names(), default=None,
                   help=f"named preset (default: paper, or the file's own); {per_experiment}")
    r.add_argument("--seed", type=int, default=None, help="seed of θ̂(0) and the noise")
    r.add_argument("--methods", default=None, help=f"comma-separated: {','.join(method_names())}")
    r.add_argument("--duration", type=float, default=None, help="run length (s)")
    r.add_argument("--integrator", choices=["rk4", "euler"], default=None, help="plant integrator")
    r.add_argument("--engine", choices=["compiled", "reference"], default=None,
                   help="plant evaluation: compiled (default) or reference (the same equations in Python)")
    r.add_argument("--snr-db", type=float, default=None, help="measurement SNR in dB (inf: no noise)")
    r.add_argument("--no-noise", action="store_true", help="no measurement noise")
    r.add_argument("--theta0-file", default=None, help="θ̂(0) from a file (one value per line, or .npy)")
    r.add_argument("--test-points-file", default=None, help="test points from a file (.npy or text rows)")
    r.add_argument("--seeds", type=int, default=None,
                   help="run seeds seed..seed+N-1 on the sweep engine and report mean ± std (resumable)")
    r.add_argument("--workers", type=int, default=None, help="with --seeds or ablation: worker processes")
    r.add_argument("--dask", default=None, metavar="ADDRESS|local", help="with --seeds or ablation: run on Dask")
    r.add_argument("--out", default=None, help="output folder (default results/<experiment>)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar, no notice of compiling")
    r.add_argument("--wait", action="store_true",
                   help="if another lbdnn process is writing into --out, wait for it instead of refusing")
    r.add_argument("--debug", action="store_true", help="show tracebacks")
    r.set_defaults(_command=_run)

    s = sub.add_parser("sweep", help="run a parallel, resumable sweep over settings",
                       description="Run a parallel, resumable sweep over settings (see docs/sweeps.md).")
    s.add_argument("config", nargs="?", help="sweep TOML file ([base] with [grid] and/or runs = [...])")
    s.add_argument("--out", required=True, help="output folder (runs/, metrics.json, table.md)")
    s.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: CPU count; 0: run in this process)")
    s.add_argument("--dask", default=None, metavar="ADDRESS|local",
                   help="run on Dask: a scheduler address (tcp://host:port) or 'local' for a LocalCluster on 127.0.0.1")
    s.add_argument("--no-progress", action="store_true", help="no progress bar, no notice of compiling")
    s.add_argument("--wait", action="store_true",
                   help="if another lbdnn process is writing into --out, wait for it instead of refusing")
    s.add_argument("--ablation", action="store_true",
                   help="run the paper's Table II ablation (6 architectures × tracking, composite × seeds)")
    s.add_argument("--seeds", type=int, default=None, help="--ablation: number of seeds (default 5)")
    s.add_argument("--duration", type=float, default=None,
                   help="--ablation: run length in s (default 100; a shorter run's steady window is its second half)")
    s.add_argument("--debug", action="store_true", help="show tracebacks")
    s.set_defaults(_command=_sweep)

    pl = sub.add_parser("plot", help="redraw the figures of a saved run")
    pl.add_argument("run_dir", metavar="DIR", help="a folder lbdnn wrote (a run, --seeds, sweep, ablation, "
                                                   "outage, faults or one of its fault cases)")
    pl.add_argument("--out", default=None, help="write the figures here instead of DIR")
    pl.add_argument("--methods", default=None, help="comma-separated: draw only these methods")
    pl.add_argument("--yscale", choices=["log", "linear"], default="log", help="y axes of the time plots")
    pl.add_argument("--tmin", type=float, default=None, help="left end of the time axes (s)")
    pl.add_argument("--tmax", type=float, default=None, help="right end of the time axes (s)")
    pl.add_argument("--format", default="png,pdf", help="comma-separated file formats: png, pdf, svg")
    pl.add_argument("--dpi", type=int, default=150, help="resolution of raster formats")
    pl.add_argument("--debug", action="store_true", help="show tracebacks")
    pl.set_defaults(_command=_plot)

    from .bench import CASES

    b = sub.add_parser("bench", help="benchmark the controller step and a full simulation")
    b.add_argument("--json", default=None, metavar="FILE", help="also write the results as JSON")
    b.add_argument("--quick", action="store_true", help="a few iterations only (checks the command)")
    b.add_argument("--cases", default=None,
                   help="comma-separated subset of: " + ", ".join(c.name.replace(" ", "-") for c in CASES))
    b.add_argument("--debug", action="store_true", help="show tracebacks")
    b.set_defaults(_command=_bench)
    return p


# ----------------------------------------------------------------------------- lbdnn run

def _config_from_args(args):
    """The settings of ``lbdnn run TARGET``: the file's or the preset's, with the flags applied."""
    from .experiments.load import load_toml

    target = args.target
    if target.endswith(".toml") or Path(target).is_file():
        cfg = load_toml(target)
        if args.preset is not None and args.preset != cfg.preset:
            raise SettingsError("--preset", "give the preset inside the TOML file (preset = \"...\"), not both")
    else:
        cfg = preset(target, args.preset or "paper")
    changes, sim, net, met = {}, {}, {}, {}
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.methods is not None:
        changes["methods"] = [m.strip() for m in args.methods.split(",") if m.strip()]
    if args.duration is not None:
        sim["duration"] = args.duration
        # A shorter run keeps the loss intervals that fall inside it (clipped at its end).
        sim["feedback_loss"] = [[a, min(b, args.duration)] for a, b in cfg.sim.feedback_loss if a < args.duration]
    if args.integrator is not None:
        sim["integrator"] = args.integrator
    if args.engine is not None:
        sim["engine"] = args.engine
    if args.snr_db is not None:
        sim["snr_db"] = args.snr_db   # validated: only +inf means "no noise"; nan and -inf are refused
    if args.no_noise:
        sim["noise"] = False
    if args.theta0_file is not None:
        net["theta0_file"] = args.theta0_file
    if args.test_points_file is not None:
        met["test_points_file"] = args.test_points_file
    if sim:
        changes["sim"] = sim
    if net:
        changes["network"] = net
    if met:
        changes["metrics"] = met
    return with_overrides(cfg, changes) if changes else cfg


def _run(args) -> int:
    from .experiments.runner import run_experiment

    if args.target in STUDIES:   # studies with their own driver
        return STUDIES[args.target](args)
    cfg = _config_from_args(args)
    out = Path(args.out or f"results/{cfg.experiment}")
    if args.seeds is not None:
        return _seeds(args, cfg, out)
    for flag in ("workers", "dask"):
        if getattr(args, flag) is not None:
            raise SettingsError(f"--{flag}", "only applies with --seeds or `lbdnn run ablation`")
    summary = run_experiment(cfg, out, progress=not args.no_progress, wait=args.wait)
    print((out / "table.md").read_text())
    print(f"results written to {out}/ (metrics.json, table.md, figures, per-method .npz)")
    failed = {m: v.get("error", "") for m, v in summary["methods"].items() if v.get("diverged") or v.get("failed")}
    if failed:
        print("failed runs (marked in metrics.json; the other methods' results are written):\n"
              + "\n".join(f"  {m}: {e}" for m, e in failed.items()), file=sys.stderr)
        return 1
    return 0


def _seeds(args, cfg, out) -> int:
    """``--seeds N``: every method × seeds cfg.seed … cfg.seed+N−1, aggregated as mean ± std."""
    from .experiments.sweeps import run_sweep, runs_from_config
    from .limits import check_count

    if args.seeds < 1:
        raise SettingsError("--seeds", f"must be ≥ 1, got {args.seeds}")
    check_count("--seeds", args.seeds, "seeds")
    runs = [r for s in range(cfg.seed, cfg.seed + args.seeds)
            for r in runs_from_config(dataclasses.replace(cfg, seed=s))]
    summary = run_sweep(runs, out, workers=args.workers, dask=args.dask, progress=not args.no_progress,
                        wait=args.wait)
    print((out / "table.md").read_text())
    return 1 if summary["failed"] else 0


def _ablation(args) -> int:
    """``lbdnn run ablation``: the paper's Table II on the sweep engine."""
    from .experiments.ablation import run_ablation

    for flag in ("preset", "methods", "integrator", "engine", "snr_db", "theta0_file", "test_points_file", "seed"):
        if getattr(args, flag) not in (None, False):
            raise SettingsError(f"--{flag.replace('_', '-')}", "does not apply to the ablation (paper preset)")
    out = Path(args.out or "results/ablation")
    summary = run_ablation(out, seeds=5 if args.seeds is None else args.seeds, duration=args.duration,
                           workers=args.workers, dask=args.dask, progress=not args.no_progress)
    print((out / "table.md").read_text())
    return 1 if summary["failed"] else 0


def _outage(args) -> int:
    """``lbdnn run outage``: the study with ``--preset --seed --seeds --methods --duration --out --workers --dask
    --no-progress`` (and the noise/integrator options); the grid, t0, recovery and bound are its defaults."""
    from .experiments.outage import DEFAULT_METHODS, run_outage

    ns = argparse.Namespace(**vars(args))
    ns.target = "uuv"
    duration = ns.duration
    ns.duration = None                        # the study sets the run length and the loss interval itself
    if ns.methods is None:
        ns.methods = ",".join(DEFAULT_METHODS)
    base = _config_from_args(ns)
    n = args.seeds
    if n is not None and n < 1:
        raise SettingsError("--seeds", f"must be ≥ 1, got {n}")
    if n is not None:
        from .limits import check_count

        check_count("--seeds", n, "seeds")
    seeds = tuple(range(base.seed, base.seed + (n or 1)))
    out = Path(args.out or "results/outage")
    res = run_outage(out, base=base, methods=base.methods, duration=duration, seeds=seeds, workers=args.workers,
                     dask=args.dask, progress=not args.no_progress)
    print((out / "table.md").read_text())
    print(f"results written to {out}/ (metrics.json, table.md, outage.png, runs/)")
    return 1 if res["sweep"]["failed"] else 0


def _faults(args) -> int:
    """``lbdnn run faults [--seed N] [--preset P] [--duration S] [--methods …] --out DIR``."""
    from .experiments.faults import DEFAULT_METHODS, run_faults

    for flag in ("integrator", "engine", "snr_db", "theta0_file", "test_points_file", "seeds", "workers", "dask"):
        if getattr(args, flag, None) is not None:
            raise SettingsError(f"--{flag.replace('_', '-')}", "does not apply to `lbdnn run faults`")
    if args.no_noise:
        raise SettingsError("--no-noise", "does not apply to `lbdnn run faults` (spikes are sized in noise σ)")
    changes = {"methods": list(DEFAULT_METHODS)}
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.methods is not None:
        changes["methods"] = [m.strip() for m in args.methods.split(",") if m.strip()]
    if args.duration is not None:
        changes["sim"] = {"duration": args.duration}
    cfg = with_overrides(preset("two-link", args.preset or "paper"), changes)
    out = Path(args.out or "results/faults")
    summary = run_faults(cfg, out, progress=not args.no_progress)
    print((out / "table.md").read_text())
    print(f"results written to {out}/ (metrics.json, table.md, <fault>/<method>.npz)")
    failed = [f"{f}/{m}" for f, per in summary["methods"].items() for m, v in per.items()
              if v.get("diverged") or v.get("failed")]
    if failed:
        print(f"failed runs: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


#: ``lbdnn run NAME`` targets that are studies over the experiments, each with its own driver.
STUDIES = {"ablation": _ablation, "outage": _outage, "faults": _faults}


# ----------------------------------------------------------------------------- lbdnn sweep / plot / bench

def _sweep(args) -> int:
    from .experiments.sweeps import load_sweep, run_sweep

    if args.ablation:
        if args.config:
            raise SettingsError("config", "give either a sweep file or --ablation, not both")
        from .experiments.ablation import run_ablation

        summary = run_ablation(args.out, seeds=5 if args.seeds is None else args.seeds, duration=args.duration,
                               workers=args.workers, dask=args.dask, progress=not args.no_progress)
    else:
        if not args.config:
            raise SettingsError("config", "name a sweep TOML file (or use --ablation)")
        for flag, v in (("--seeds", args.seeds), ("--duration", args.duration)):
            if v is not None:
                raise SettingsError(flag, "only applies with --ablation; set it in the sweep file instead")
        runs = load_sweep(args.config)
        summary = run_sweep(runs, args.out, workers=args.workers, dask=args.dask, progress=not args.no_progress,
                            wait=args.wait)
    print(Path(args.out, "table.md").read_text())
    if summary["failed"]:
        print(f"sweep: {len(summary['failed'])} runs failed; rerun to retry them", file=sys.stderr)
        return 1
    return 0


def _plot(args) -> int:
    from .experiments.redraw import redraw
    from .figure_options import FigureOptions

    methods = None if args.methods is None else tuple(m.strip() for m in args.methods.split(",") if m.strip())
    opts = FigureOptions(methods=methods, yscale=args.yscale, tmin=args.tmin, tmax=args.tmax,
                         formats=tuple(f.strip() for f in args.format.split(",") if f.strip()), dpi=args.dpi)
    for p in redraw(args.run_dir, args.out, opts):
        print(p)
    return 0


def _bench(args) -> int:
    from .bench import run_bench

    return run_bench(json_path=args.json, quick=args.quick, cases=args.cases)


def _silence_stdout() -> None:
    """The reader of stdout went away (``lbdnn run … | head``): send what is left to /dev/null, so the
    interpreter's final flush does not print a BrokenPipeError of its own."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv=None) -> int:
    """The ``lbdnn`` command: parse ``argv`` (default ``sys.argv[1:]``), run it, return the exit code.

    Every error ends here as one line on stderr and an exit code: 2 for bad input (settings, flags,
    files, output paths), 1 for a run that failed (divergence, a full disk, an unexpected error), 130
    for Ctrl-C.  ``--debug`` re-raises to show the traceback."""
    argv = sys.argv[1:] if argv is None else argv
    parser = _parser()
    args = parser.parse_args(argv)
    debug = args.debug
    from . import jit

    # a cold cache costs a minute or two of compiling before the first sample: say so, unless asked not to
    jit.compile_notice = None if getattr(args, "no_progress", False) else jit.print_compile_notice
    try:
        rc = int(args._command(args) or 0)
        sys.stdout.flush()   # a closed pipe shows up here, inside the handlers below
        return rc
    except SettingsError as exc:
        if debug:
            raise
        print(f"lbdnn: invalid settings: {exc}", file=sys.stderr)
        return 2
    except InputError as exc:
        if debug:
            raise
        print(f"lbdnn: {exc}", file=sys.stderr)
        return 2
    except LbdnnError as exc:
        if debug:
            raise
        print(f"lbdnn: run failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("lbdnn: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        _silence_stdout()
        print("lbdnn: stopped: the output pipe was closed (results already written stay valid)", file=sys.stderr)
        return 1
    except RecursionError:
        if debug:
            raise
        print("lbdnn: invalid input: nested too deeply to read (a settings, sweep or results file?)", file=sys.stderr)
        return 2
    except MemoryError:
        if debug:
            raise
        print("lbdnn: run failed: out of memory (the run needs more than this machine has; "
              "docs/settings.md, resource limits)", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - the boundary: no traceback reaches the user
        if debug:
            raise
        where = f" ({exc.filename})" if isinstance(exc, OSError) and exc.filename else ""
        print(f"lbdnn: run failed: {type(exc).__name__}{where}: {exc} (--debug shows the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
