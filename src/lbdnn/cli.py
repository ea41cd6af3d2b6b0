"""Command line: ``lbdnn run two-link [--seed N] [--methods …] [--duration S] --out DIR``.

Exit codes: 0 success, 1 a run failed (e.g. diverged), 2 bad usage or settings.
A user's mistake never prints a traceback; ``--debug`` shows it.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from .errors import InputError, LbdnnError, SettingsError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lbdnn", description="Composite adaptive Lb-DNN control experiments.")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run an experiment (two-link, uuv, panda) or a TOML settings file")
    r.add_argument("target", help="experiment (two-link, uuv, panda, ablation, outage, faults) or path to a .toml settings file (custom plants: docs/own_system.md)")
    r.add_argument("--preset", choices=["paper", "published", "mujoco"], default=None,
                   help="named preset (default: paper, or the file's own); panda: paper (Pinocchio truth) or mujoco")
    r.add_argument("--seed", type=int, default=None, help="seed of θ̂(0) and the noise")
    r.add_argument("--methods", default=None, help="comma-separated: composite,tracking,observer,pd,mpc")
    r.add_argument("--duration", type=float, default=None, help="run length (s)")
    r.add_argument("--integrator", choices=["rk4", "euler"], default=None, help="plant integrator")
    r.add_argument("--snr-db", type=float, default=None, help="measurement SNR in dB (inf: no noise)")
    r.add_argument("--no-noise", action="store_true", help="no measurement noise")
    r.add_argument("--theta0-file", default=None, help="θ̂(0) from a file (one value per line, or .npy)")
    r.add_argument("--test-points-file", default=None, help="test points from a file (.npy or text rows)")
    r.add_argument("--seeds", type=int, default=None,
                   help="run seeds seed..seed+N-1 on the sweep engine and report mean ± std (resumable)")
    r.add_argument("--workers", type=int, default=None, help="with --seeds or ablation: worker processes")
    r.add_argument("--dask", default=None, metavar="ADDRESS|local", help="with --seeds or ablation: run on Dask")
    r.add_argument("--out", default=None, help="output folder (default results/<experiment>)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--wait", action="store_true",
                   help="if another lbdnn process is writing into --out, wait for it instead of refusing")
    r.add_argument("--debug", action="store_true", help="show tracebacks")
    # Further commands live in their own modules, each with add_arguments(parser) and run(args) -> int.
    for name, module, help_ in PLUGINS:
        sp = sub.add_parser(name, help=help_)
        sp.add_argument("--debug", action="store_true", help="show tracebacks")
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            sp.set_defaults(_plugin=None)
            continue
        mod.add_arguments(sp)
        sp.set_defaults(_plugin=mod)
    return p


#: ``lbdnn run NAME`` targets served by a module's ``run_cli(args) -> int``.
RUN_PLUGINS = {"outage": "lbdnn.experiments.outage", "faults": "lbdnn.experiments.faults"}

#: (command, module, help) — modules providing add_arguments(parser) and run(args) -> int.
PLUGINS = [
    ("bench", "lbdnn.bench", "benchmark the controller step and a full simulation"),
    ("sweep", "lbdnn.sweep", "run a parallel, resumable sweep over settings"),
    ("plot", "lbdnn.plotting", "redraw the figures of a saved run"),
]


def _config_from_args(args):
    from .config import load_toml, preset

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
    if changes:
        from .config import _build, ExperimentConfig

        cfg = _build(ExperimentConfig, cfg, changes, "")
    return cfg


def _run(args) -> int:
    from .experiments.runner import run_experiment

    if args.target == "ablation":
        return _ablation(args)
    if args.target in RUN_PLUGINS:   # experiments with their own driver: run_cli(args) -> int
        return int(importlib.import_module(RUN_PLUGINS[args.target]).run_cli(args) or 0)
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


def _ablation(args) -> int:
    """``lbdnn run ablation``: the paper's Table II on the sweep engine."""
    from .sweep_ablation import run_ablation

    for flag in ("preset", "methods", "integrator", "snr_db", "theta0_file", "test_points_file", "seed"):
        if getattr(args, flag) not in (None, False):
            raise SettingsError(f"--{flag.replace('_', '-')}", "does not apply to the ablation (paper preset)")
    if args.seeds is not None and args.seeds < 2:
        raise SettingsError("--seeds", f"the ablation's paired test needs at least 2 seeds, got {args.seeds}")
    out = Path(args.out or "results/ablation")
    summary = run_ablation(out, seeds=5 if args.seeds is None else args.seeds, duration=args.duration,
                           workers=args.workers, dask=args.dask, progress=not args.no_progress)
    print((out / "table.md").read_text())
    return 1 if summary["failed"] else 0


def _seeds(args, cfg, out) -> int:
    """``--seeds N``: every method × seeds cfg.seed … cfg.seed+N−1, aggregated as mean ± std."""
    import dataclasses

    from .sweep import run_sweep, runs_from_config

    if args.seeds < 1:
        raise SettingsError("--seeds", f"must be ≥ 1, got {args.seeds}")
    from .limits import check_count

    check_count("--seeds", args.seeds, "seeds")
    runs = [r for s in range(cfg.seed, cfg.seed + args.seeds)
            for r in runs_from_config(dataclasses.replace(cfg, seed=s))]
    summary = run_sweep(runs, out, workers=args.workers, dask=args.dask, progress=not args.no_progress,
                        wait=args.wait)
    print((out / "table.md").read_text())
    return 1 if summary["failed"] else 0


def _dispatch(args) -> int:
    if args.command == "run":
        return _run(args)
    plugin = getattr(args, "_plugin", None)
    if plugin is None:
        print(f"lbdnn: command {args.command!r} is not available in this installation", file=sys.stderr)
        return 2
    return int(plugin.run(args) or 0)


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
    """The ``lbdnn`` command.  Every error ends here as one line on stderr and an exit code: 2 for bad
    input (settings, flags, files, output paths), 1 for a run that failed (divergence, a full disk, an
    unexpected error), 130 for Ctrl-C.  ``--debug`` re-raises to show the traceback."""
    argv = sys.argv[1:] if argv is None else argv
    parser = _parser()
    args = parser.parse_args(argv)
    debug = args.debug
    try:
        rc = _dispatch(args)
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
